"""A pinocchio-free kinematic description of a robot, parsed from the URDF with the standard library.

The batched training world runs on machines where only torch and numpy exist (the GPU box), so it
builds its kinematics from a :class:`KinematicChain` rather than from pinocchio. The chain holds
what batched FK and collision checks need: joint placements and axes, limits, link frames, and the
collision capsules. ``tests/robot/test_chain.py`` checks it against pinocchio.
"""

from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolaware_core.errors import RobotModelError, WorkcellError
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.robot.capsules import Capsule, segment_distance
from toolaware_core.workcell.checks import resolve_urdf_path
from toolaware_core.workcell.schema import Workcell

DESCRIPTIONS = Path(__file__).parent / "descriptions"

BUILTIN_HOME = {
    "indy7": (0.0, 0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0),
    "ur5e": (0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0),
}
"""Home configurations of the built-in robots [rad]."""

BUILTIN_FLANGE = "flange"
"""Name of the tool flange frame of the built-in robots."""


def builtin_urdf_path(name: str) -> Path:
    """Path of a built-in URDF shipped as package data."""
    return DESCRIPTIONS / f"{name}.urdf"


def _floats(text: str | None, n: int, default: float = 0.0) -> np.ndarray:
    if text is None:
        return np.full(n, default)
    vals = np.array([float(v) for v in text.split()])
    if vals.shape != (n,):
        raise RobotModelError(f"expected {n} numbers, got {text!r}")
    return vals


def _origin(el: ET.Element | None) -> np.ndarray:
    o = None if el is None else el.find("origin")
    if o is None:
        return np.eye(4)
    return make_transform(_floats(o.get("xyz"), 3), _floats(o.get("rpy"), 3))


@dataclass(frozen=True)
class KinematicChain:
    """Joints, limits, link frames and capsules of a robot (base frame = URDF root link).

    Attributes:
        joint_names: actuated joints in configuration order.
        parents: for each actuated joint, the index (into joint_names) of the actuated joint it hangs from,
            or -1 for the base. Fixed joints are folded into the placements.
        T_parent_joint: (nj, 4, 4) placement of each joint frame in its parent joint frame (at q = 0).
        axes: (nj, 3) unit rotation axis of each joint in its own frame.
        q_lower, q_upper: (nj,) position limits [rad]; dq_max: (nj,) speed limits [rad/s].
        q_home: (nj,) home configuration [rad].
        link_joint: for each link name, the index of the joint frame it moves with (-1 = base).
        T_joint_link: for each link name, its (4, 4) pose in that joint frame.
        ee_frame: name of the flange link.
        capsules: collision capsules in their link frames.
        T_world_base: (4, 4) pose of the base in the world.
    """

    joint_names: list[str]
    parents: list[int]
    T_parent_joint: np.ndarray
    axes: np.ndarray
    q_lower: np.ndarray
    q_upper: np.ndarray
    dq_max: np.ndarray
    q_home: np.ndarray
    link_joint: dict[str, int]
    T_joint_link: dict[str, np.ndarray]
    ee_frame: str
    capsules: list[Capsule]
    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def nq(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    def joint_transforms(self, q: np.ndarray) -> np.ndarray:
        """T_base_joint (nj, 4, 4) at one configuration q (nj,) [rad] (numpy reference FK)."""
        out = np.empty((self.nq, 4, 4))
        for j in range(self.nq):
            a = self.axes[j]
            R = make_transform((0, 0, 0), (0, 0, 0))
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            R[:3, :3] = np.eye(3) + np.sin(q[j]) * K + (1 - np.cos(q[j])) * K @ K
            T = self.T_parent_joint[j] @ R
            out[j] = T if self.parents[j] < 0 else out[self.parents[j]] @ T
        return out

    def link_pose(self, q: np.ndarray, link: str) -> np.ndarray:
        """T_base_link (4, 4) of one link at configuration q."""
        j = self.link_joint[link]
        parent = np.eye(4) if j < 0 else self.joint_transforms(q)[j]
        return parent @ self.T_joint_link[link]

    def capsule_segments(self, q: np.ndarray) -> np.ndarray:
        """Capsule end points in the base frame, (n_capsules, 2, 3) [m]."""
        Tj = self.joint_transforms(q)
        out = np.empty((len(self.capsules), 2, 3))
        for i, c in enumerate(self.capsules):
            j = self.link_joint[c.link]
            T = (np.eye(4) if j < 0 else Tj[j]) @ self.T_joint_link[c.link]
            out[i, 0] = T[:3, :3] @ c.p0 + T[:3, 3]
            out[i, 1] = T[:3, :3] @ c.p1 + T[:3, 3]
        return out

    def self_collision_pairs(self) -> list[tuple[int, int]]:
        """Capsule pairs checked for self-collision.

        Excluded, as a setup assistant would: capsules on the same or on adjacent links (one joint
        apart, fixed joints merged) and pairs that already touch at the home configuration.
        """
        seg = self.capsule_segments(self.q_home)
        pairs = []
        for i, j in itertools.combinations(range(len(self.capsules)), 2):
            ci, cj = self.capsules[i], self.capsules[j]
            ji, jj = self.link_joint[ci.link], self.link_joint[cj.link]
            adjacent = (
                ji == jj or (jj >= 0 and self.parents[jj] == ji) or (ji >= 0 and self.parents[ji] == jj)
            )
            if adjacent:
                continue
            if segment_distance(seg[i, 0], seg[i, 1], seg[j, 0], seg[j, 1]) <= ci.radius + cj.radius:
                continue
            pairs.append((i, j))
        return pairs


def parse_urdf_chain(urdf_path: Path, capsules: list[Capsule] | None = None) -> KinematicChain:
    """Kinematic chain of a URDF (revolute, continuous and fixed joints), without pinocchio.

    Args:
        urdf_path: the URDF file.
        capsules: collision capsules; None reads URDF cylinder/sphere/box collisions (meshes need
            :func:`toolaware_core.robot.capsules.capsules_from_urdf`, which uses trimesh).
    """
    try:
        root = ET.parse(urdf_path).getroot()
    except (ET.ParseError, OSError) as e:
        raise RobotModelError(f"cannot parse URDF {urdf_path}: {e}") from e
    links = [lk.get("name", "") for lk in root.findall("link")]
    joints = root.findall("joint")
    children = {j.find("child").get("link"): j for j in joints}  # type: ignore[union-attr]
    roots = [lk for lk in links if lk not in children]
    if len(roots) != 1:
        raise RobotModelError(f"{urdf_path}: expected one root link, found {roots}")
    by_parent: dict[str, list[ET.Element]] = {}
    for j in joints:
        by_parent.setdefault(j.find("parent").get("link"), []).append(j)  # type: ignore[union-attr,arg-type]
    names, parents, placements, axes, lo, hi, vel = [], [], [], [], [], [], []
    link_joint: dict[str, int] = {roots[0]: -1}
    T_joint_link: dict[str, np.ndarray] = {roots[0]: np.eye(4)}
    stack = [roots[0]]
    while stack:  # depth-first, URDF order: the configuration order pinocchio uses
        parent_link = stack.pop(0)
        for j in by_parent.get(parent_link, []):
            child = j.find("child").get("link")  # type: ignore[union-attr]
            T = T_joint_link[parent_link] @ _origin(j)
            kind = j.get("type")
            if kind in ("revolute", "continuous"):
                ax = j.find("axis")
                axis = _floats(ax.get("xyz") if ax is not None else None, 3, 0.0)
                if ax is None:
                    axis = np.array([1.0, 0.0, 0.0])
                lim = j.find("limit")
                if kind == "continuous":
                    lo.append(-np.inf)
                    hi.append(np.inf)
                else:
                    lo.append(float(lim.get("lower", 0.0)) if lim is not None else 0.0)
                    hi.append(float(lim.get("upper", 0.0)) if lim is not None else 0.0)
                vel.append(float(lim.get("velocity", 0.0)) if lim is not None else 0.0)
                names.append(j.get("name", ""))
                parents.append(link_joint[parent_link])
                placements.append(T)
                axes.append(axis / np.linalg.norm(axis))
                link_joint[child] = len(names) - 1  # type: ignore[index]
                T_joint_link[child] = np.eye(4)  # type: ignore[index]
            elif kind == "fixed":
                link_joint[child] = link_joint[parent_link]  # type: ignore[index]
                T_joint_link[child] = T  # type: ignore[index]
            else:
                raise RobotModelError(f"{urdf_path}: joint {j.get('name')} of type {kind} is not supported")
            stack.insert(0, child)  # type: ignore[arg-type]
    if capsules is None:
        capsules = _primitive_capsules(root)
    nj = len(names)
    return KinematicChain(
        joint_names=names,
        parents=parents,
        T_parent_joint=np.array(placements).reshape(nj, 4, 4),
        axes=np.array(axes).reshape(nj, 3),
        q_lower=np.array(lo),
        q_upper=np.array(hi),
        dq_max=np.array(vel),
        q_home=np.zeros(nj),
        link_joint=link_joint,
        T_joint_link=T_joint_link,
        ee_frame=BUILTIN_FLANGE,
        capsules=capsules,
    )


def _primitive_capsules(root: ET.Element) -> list[Capsule]:
    from toolaware_core.robot.capsules import capsule_from_primitive

    out = []
    for lk in root.findall("link"):
        for col in lk.findall("collision"):
            T = _origin(col)
            g = col.find("geometry")
            if g is None or len(g) == 0:
                continue
            shape = g[0]
            if shape.tag == "mesh":
                raise RobotModelError(
                    f"link {lk.get('name')} has mesh collision geometry: load it with load_robot() (trimesh)"
                )
            dims = {k: _floats(v, 3) if k == "size" else float(v) for k, v in shape.attrib.items()}
            out.append(capsule_from_primitive(lk.get("name", ""), T, shape.tag, dims))
    return out


def load_chain(wc: Workcell, capsules: list[Capsule] | None = None) -> KinematicChain:
    """The workcell's robot as a :class:`KinematicChain` (limit overrides, home and base applied).

    Raises:
        WorkcellError: a field of ``wc.robot`` does not fit the robot description.
        RobotModelError: the URDF cannot be parsed.
    """
    cfg = wc.robot
    urdf = resolve_urdf_path(wc) or builtin_urdf_path(cfg.model)
    chain = parse_urdf_chain(urdf, capsules)
    names = chain.joint_names
    lo, hi, vel = chain.q_lower.copy(), chain.q_upper.copy(), chain.dq_max.copy()
    for k, ov in enumerate(cfg.limit_overrides):
        if ov.joint not in names:
            raise WorkcellError(f"robot.limit_overrides[{k}].joint", ov.joint, f"one of {names}")
        j = names.index(ov.joint)
        lo[j] = ov.lower if ov.lower is not None else lo[j]
        hi[j] = ov.upper if ov.upper is not None else hi[j]
        vel[j] = ov.velocity if ov.velocity is not None else vel[j]
        if lo[j] >= hi[j]:
            raise WorkcellError(
                f"robot.limit_overrides[{k}]",
                {"joint": ov.joint, "lower": float(lo[j]), "upper": float(hi[j])},
                "lower < upper after applying the override",
            )
    if np.any(vel <= 0) or not np.all(np.isfinite(vel)):
        raise RobotModelError(f"{urdf}: every joint needs a positive finite velocity limit")
    if cfg.home:
        home = np.array(cfg.home, float)
    elif cfg.model in BUILTIN_HOME:
        home = np.array(BUILTIN_HOME[cfg.model], float)
    else:
        home = np.clip(np.zeros(len(names)), lo, hi)
    if home.shape != (len(names),):
        raise WorkcellError("robot.home", list(home), f"{len(names)} joint angles [rad]")
    if np.any(home < lo) or np.any(home > hi):
        raise WorkcellError("robot.home", list(home), f"angles within the joint limits {list(zip(lo, hi))}")
    ee = cfg.ee_frame or BUILTIN_FLANGE
    if ee not in chain.link_joint:
        raise WorkcellError("robot.ee_frame", ee, f"a link of the URDF: {sorted(chain.link_joint)}")
    if not chain.capsules:
        raise RobotModelError(f"{urdf}: no collision geometry found on any link")
    return KinematicChain(
        joint_names=names,
        parents=chain.parents,
        T_parent_joint=chain.T_parent_joint,
        axes=chain.axes,
        q_lower=lo,
        q_upper=hi,
        dq_max=vel,
        q_home=home,
        link_joint=chain.link_joint,
        T_joint_link=chain.T_joint_link,
        ee_frame=ee,
        capsules=chain.capsules,
        T_world_base=make_transform(cfg.base.xyz, cfg.base.rpy),
    )
