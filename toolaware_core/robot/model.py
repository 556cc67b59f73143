"""The robot of a workcell for the runtime: a :class:`KinematicChain` plus a pinocchio model.

Kinematics here are in the robot base frame; ``T_world_base`` places the base in the world.
Training code that must run without pinocchio uses :func:`toolaware_core.robot.chain.load_chain`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

from toolaware_core.errors import RobotModelError
from toolaware_core.robot.capsules import Capsule, capsules_from_urdf
from toolaware_core.robot.chain import KinematicChain, builtin_urdf_path, load_chain
from toolaware_core.workcell.checks import resolve_urdf_path
from toolaware_core.workcell.schema import Workcell

__all__ = ["RobotModel", "builtin_urdf_path", "load_robot"]


@dataclass
class RobotModel:
    """Kinematic and collision model of one arm (pinocchio for FK, Jacobians and IK).

    Attributes:
        urdf_path: the URDF it was built from.
        chain: the pinocchio-free description (limits, capsules, placements).
        model: the pinocchio model (base frame = URDF root), limits replaced by the chain's.
    """

    urdf_path: Path
    chain: KinematicChain
    model: pin.Model
    data: pin.Data = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.data = self.model.createData()

    @property
    def nq(self) -> int:
        """Number of joints."""
        return self.chain.nq

    @property
    def joint_names(self) -> list[str]:
        """Actuated joints in configuration order."""
        return self.chain.joint_names

    @property
    def q_lower(self) -> np.ndarray:
        """Lower position limits (nq,) [rad]."""
        return self.chain.q_lower

    @property
    def q_upper(self) -> np.ndarray:
        """Upper position limits (nq,) [rad]."""
        return self.chain.q_upper

    @property
    def dq_max(self) -> np.ndarray:
        """Speed limits (nq,) [rad/s]."""
        return self.chain.dq_max

    @property
    def q_home(self) -> np.ndarray:
        """Home configuration (nq,) [rad]."""
        return self.chain.q_home

    @property
    def ee_frame(self) -> str:
        """Name of the flange frame."""
        return self.chain.ee_frame

    @property
    def T_world_base(self) -> np.ndarray:
        """(4, 4) pose of the base in the world."""
        return self.chain.T_world_base

    @property
    def capsules(self) -> list[Capsule]:
        """Collision capsules, each in its link's frame."""
        return self.chain.capsules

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
        return self.chain.self_collision_pairs()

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
    urdf = resolve_urdf_path(wc) or builtin_urdf_path(wc.robot.model)
    chain = load_chain(wc, capsules_from_urdf(urdf))
    try:
        model = pin.buildModelFromUrdf(str(urdf))
    except Exception as e:  # pinocchio raises plain RuntimeError/ValueError
        raise RobotModelError(f"cannot parse URDF {urdf}: {e}") from e
    names = [model.names[i] for i in range(1, model.njoints)]
    if model.nq != model.nv or names != chain.joint_names:
        raise RobotModelError(f"{urdf}: only revolute joints are supported (got {names})")
    model.lowerPositionLimit = chain.q_lower.copy()
    model.upperPositionLimit = chain.q_upper.copy()
    model.velocityLimit = chain.dq_max.copy()
    return RobotModel(urdf_path=urdf, chain=chain, model=model)
