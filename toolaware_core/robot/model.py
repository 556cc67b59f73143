"""The robot of a workcell: URDF, pinocchio model, limits, collision capsules.

Kinematics here are in the robot base frame; ``T_world_base`` places the base in the world.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

from toolaware_core.errors import RobotModelError, WorkcellError
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.robot.capsules import Capsule, capsules_from_urdf, self_collision_pairs
from toolaware_core.workcell.checks import resolve_urdf_path
from toolaware_core.workcell.schema import Workcell

DESCRIPTIONS = Path(__file__).parent / "descriptions"

BUILTIN_HOME = {
    "indy7": (0.0, 0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0),
    "ur5e": (0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0),
}
"""Home configurations of the built-in robots [rad]."""

BUILTIN_FLANGE = "flange"


def builtin_urdf_path(name: str) -> Path:
    """Path of a built-in URDF shipped as package data."""
    return DESCRIPTIONS / f"{name}.urdf"


@dataclass
class RobotModel:
    """Kinematic and collision model of one arm (pinocchio underneath).

    Attributes:
        urdf_path: the URDF it was built from.
        model: the pinocchio model (base frame = URDF root).
        joint_names: names of the actuated joints, in configuration order.
        q_lower, q_upper: position limits (nq,) [rad].
        dq_max: speed limits (nq,) [rad/s].
        q_home: home configuration (nq,) [rad].
        ee_frame: name of the flange frame.
        T_world_base: (4, 4) pose of the base in the world.
        capsules: collision capsules, each in its link's frame.
    """

    urdf_path: Path
    model: pin.Model
    joint_names: list[str]
    q_lower: np.ndarray
    q_upper: np.ndarray
    dq_max: np.ndarray
    q_home: np.ndarray
    ee_frame: str
    T_world_base: np.ndarray
    capsules: list[Capsule]
    data: pin.Data = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.data = self.model.createData()

    @property
    def nq(self) -> int:
        """Number of joints."""
        return int(self.model.nq)

    @cached_property
    def ee_frame_id(self) -> int:
        """pinocchio frame index of the flange."""
        return int(self.model.getFrameId(self.ee_frame))

    @cached_property
    def link_frame_ids(self) -> dict[str, int]:
        """pinocchio frame index of every link (body frame) by name."""
        return {f.name: i for i, f in enumerate(self.model.frames) if f.type == pin.FrameType.BODY}

    @cached_property
    def self_collision_pairs(self) -> list[tuple[int, int]]:
        """Capsule index pairs checked for self-collision (non-adjacent, apart at home)."""
        return self_collision_pairs(self)

    def fk(self, q: np.ndarray, frame: str | None = None) -> np.ndarray:
        """T_base_frame (4, 4) of one frame (default: the flange) at configuration q [rad]."""
        fid = self.ee_frame_id if frame is None else int(self.model.getFrameId(frame))
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return self.data.oMf[fid].homogeneous.copy()

    def link_poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """T_base_link (4, 4) of every link at configuration q."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return {n: self.data.oMf[i].homogeneous.copy() for n, i in self.link_frame_ids.items()}

    def capsule_segments(self, q: np.ndarray) -> np.ndarray:
        """Capsule end points in the base frame, (n_capsules, 2, 3) [m]."""
        poses = self.link_poses(q)
        out = np.empty((len(self.capsules), 2, 3))
        for i, c in enumerate(self.capsules):
            T = poses[c.link]
            out[i, 0] = T[:3, :3] @ c.p0 + T[:3, 3]
            out[i, 1] = T[:3, :3] @ c.p1 + T[:3, 3]
        return out

    def clamp(self, q: np.ndarray) -> np.ndarray:
        """q clipped to the position limits."""
        return np.clip(q, self.q_lower, self.q_upper)


def load_robot(wc: Workcell) -> RobotModel:
    """Build the robot model of a workcell (built-in or URDF; limit overrides applied).

    Raises:
        WorkcellError: a field of ``wc.robot`` does not fit the robot description.
        RobotModelError: the URDF cannot be parsed.
    """
    cfg = wc.robot
    urdf = resolve_urdf_path(wc) or builtin_urdf_path(cfg.model)
    try:
        model = pin.buildModelFromUrdf(str(urdf))
    except Exception as e:  # pinocchio raises plain RuntimeError/ValueError
        raise RobotModelError(f"cannot parse URDF {urdf}: {e}") from e
    if model.nq != model.nv:
        raise RobotModelError(f"{urdf}: only revolute/prismatic joints are supported (nq != nv)")
    joint_names = [model.names[i] for i in range(1, model.njoints)]
    q_lower = np.array(model.lowerPositionLimit, float)
    q_upper = np.array(model.upperPositionLimit, float)
    dq_max = np.array(model.velocityLimit, float)
    for k, ov in enumerate(cfg.limit_overrides):
        if ov.joint not in joint_names:
            raise WorkcellError(f"robot.limit_overrides[{k}].joint", ov.joint, f"one of {joint_names}")
        j = joint_names.index(ov.joint)
        if ov.lower is not None:
            q_lower[j] = ov.lower
        if ov.upper is not None:
            q_upper[j] = ov.upper
        if ov.velocity is not None:
            dq_max[j] = ov.velocity
        if q_lower[j] >= q_upper[j]:
            raise WorkcellError(
                f"robot.limit_overrides[{k}]",
                {"joint": ov.joint, "lower": float(q_lower[j]), "upper": float(q_upper[j])},
                "lower < upper after applying the override",
            )
    if np.any(dq_max <= 0) or not np.all(np.isfinite(dq_max)):
        raise RobotModelError(f"{urdf}: every joint needs a positive finite velocity limit")
    model.lowerPositionLimit = q_lower
    model.upperPositionLimit = q_upper
    model.velocityLimit = dq_max
    if cfg.home:
        q_home = np.array(cfg.home, float)
    elif cfg.model in BUILTIN_HOME:
        q_home = np.array(BUILTIN_HOME[cfg.model], float)
    else:
        q_home = np.clip(np.zeros(model.nq), q_lower, q_upper)
    if q_home.shape != (model.nq,):
        raise WorkcellError("robot.home", list(q_home), f"{model.nq} joint angles [rad]")
    if np.any(q_home < q_lower) or np.any(q_home > q_upper):
        raise WorkcellError(
            "robot.home", list(q_home), f"angles within the joint limits {list(zip(q_lower, q_upper))}"
        )
    ee = cfg.ee_frame or BUILTIN_FLANGE
    if not model.existFrame(ee):
        names = [f.name for f in model.frames]
        raise WorkcellError("robot.ee_frame", ee, f"a frame of the URDF: {names}")
    capsules = capsules_from_urdf(urdf)
    if not capsules:
        raise RobotModelError(f"{urdf}: no collision geometry found on any link")
    return RobotModel(
        urdf_path=urdf,
        model=model,
        joint_names=joint_names,
        q_lower=q_lower,
        q_upper=q_upper,
        dq_max=dq_max,
        q_home=q_home,
        ee_frame=ee,
        T_world_base=make_transform(cfg.base.xyz, cfg.base.rpy),
        capsules=capsules,
    )
