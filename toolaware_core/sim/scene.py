"""The MuJoCo scene of a workcell, generated as MJCF.

- The robot from its kinematic chain (the URDF as parsed by :func:`toolaware_core.robot.load_chain`):
  one body per joint at its placement, hinge joints with the URDF limits, one capsule geom per
  collision capsule (URDF cylinders are read as capsules), position actuators with joint armature.
- Gravity off, as the paper's simulation (position servos then track without steady-state error).
- Fixtures (the table ...) as static boxes / cylinders; the tool box as a geom on the flange body.
- Obstacles as mocap bodies (scripted motion is applied by :class:`~toolaware_core.sim.world.SimWorld`).

Collision filtering (contype / conaffinity bit masks): robot-robot contacts are off, robot links that
already touch a fixture at home (the base on the table) ignore fixtures, and the robot and the tool
collide with obstacles and fixtures. Names: joints as in the URDF, robot geoms ``robot/<i>`` (capsule
index), ``tool``, ``fixture/<name>``, obstacle bodies and geoms ``obstacle/<k>``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolaware_core.geometry.transforms import make_transform
from toolaware_core.robot.chain import KinematicChain
from toolaware_core.workcell.schema import ShapeName, ToolBox, Workcell

ROBOT_TYPE, ROBOT_AFF = 1, 2
BASE_TYPE, BASE_AFF = 4, 8
ENV_TYPE, ENV_AFF = 2, 1
OBST_TYPE, OBST_AFF = 2 | 8, 1 | 4


@dataclass(frozen=True)
class ServoGains:
    """Position actuators of the simulated arm."""

    kp: float = 4000.0
    """Stiffness [N m / rad]."""
    kv: float = 250.0
    """Damping [N m s / rad]."""
    armature: float = 1.0
    """Reflected rotor inertia per joint [kg m^2] (geared arm; keeps the servo well conditioned)."""


@dataclass(frozen=True)
class ObstacleGeom:
    """Shape and size of one mocap obstacle (its motion is scripted elsewhere)."""

    shape: ShapeName
    """``box`` or ``cylinder``."""
    size: tuple[float, float, float]
    """Edge lengths, or (diameter, diameter, height) [m]."""
    xyz: tuple[float, float, float] = (0.0, 0.0, -10.0)
    """Initial centre, world frame [m] (parked below the floor by default)."""


@dataclass(frozen=True)
class SceneSpec:
    """Everything the MJCF is generated from."""

    workcell: Workcell
    """The cell (robot base, fixtures)."""
    tool_box: ToolBox
    """Tool box on the flange."""
    obstacles: tuple[ObstacleGeom, ...] = ()
    """Mocap obstacles."""
    physics_hz: float = 500.0
    """Physics rate [Hz] (timestep = 1 / physics_hz)."""
    gains: ServoGains = field(default_factory=ServoGains)
    """Servo gains."""


def _f(v: np.ndarray | tuple[float, ...]) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def _quat(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return q


def _shape_xml(shape: ShapeName, size: tuple[float, float, float]) -> str:
    if shape == "box":
        return f'type="box" size="{_f(np.asarray(size) / 2)}"'
    return f'type="cylinder" size="{size[0] / 2:.9g} {size[2] / 2:.9g}"'


def _touches_fixtures(wc: Workcell, chain: KinematicChain) -> set[int]:
    """Capsule indices that touch a fixture at the home configuration (base on the table)."""
    seg = chain.capsule_segments(chain.q_home)
    T_wb = make_transform(wc.robot.base.xyz, wc.robot.base.rpy)
    out = set()
    for i, c in enumerate(chain.capsules):
        p = np.linspace(seg[i, 0], seg[i, 1], 16) @ T_wb[:3, :3].T + T_wb[:3, 3]
        for fx in wc.fixtures:
            T = make_transform(fx.pose.xyz, fx.pose.rpy)
            local = (p - T[:3, 3]) @ T[:3, :3]
            half = np.asarray(fx.size) / 2
            if fx.shape == "box":
                d = np.linalg.norm(np.maximum(np.abs(local) - half, 0), axis=1)
            else:
                dr = np.maximum(np.linalg.norm(local[:, :2], axis=1) - half[0], 0)
                dz = np.maximum(np.abs(local[:, 2]) - half[2], 0)
                d = np.hypot(dr, dz)
            if d.min() <= c.radius + 1e-3:
                out.add(i)
    return out


def tool_geom_pose(chain: KinematicChain, tool: ToolBox) -> tuple[int, np.ndarray]:
    """(joint index of the flange, (3,) tool box centre in that joint's frame [m])."""
    j = chain.link_joint[chain.ee_frame]
    T = chain.T_joint_link[chain.ee_frame]
    return j, T[:3, :3] @ np.asarray(tool.offset) + T[:3, 3]


def build_mjcf(spec: SceneSpec, chain: KinematicChain) -> str:
    """The MJCF text of the scene."""
    wc = spec.workcell
    g = spec.gains
    base_like = _touches_fixtures(wc, chain)
    geoms_by_joint: dict[int, list[str]] = {}
    for i, c in enumerate(chain.capsules):
        j = chain.link_joint[c.link]
        T = chain.T_joint_link[c.link]
        p0, p1 = T[:3, :3] @ c.p0 + T[:3, 3], T[:3, :3] @ c.p1 + T[:3, 3]
        ct, ca = (BASE_TYPE, BASE_AFF) if i in base_like else (ROBOT_TYPE, ROBOT_AFF)
        if np.linalg.norm(p1 - p0) < 1e-6:
            shape = f'type="sphere" size="{c.radius:.9g}" pos="{_f(p0)}"'
        else:
            shape = f'type="capsule" size="{c.radius:.9g}" fromto="{_f(p0)} {_f(p1)}"'
        geoms_by_joint.setdefault(j, []).append(
            f'<geom name="robot/{i}" {shape} contype="{ct}" conaffinity="{ca}" rgba="0.85 0.85 0.88 1"/>'
        )
    jt, tool_pos = tool_geom_pose(chain, spec.tool_box)
    tool_xml = (
        f'<geom name="tool" type="box" size="{_f(np.asarray(spec.tool_box.size) / 2)}" pos="{_f(tool_pos)}"'
        f' contype="{ROBOT_TYPE}" conaffinity="{ROBOT_AFF}" rgba="0.95 0.6 0.1 0.6" mass="0.5"/>'
    )
    geoms_by_joint.setdefault(jt, []).append(tool_xml)

    children: dict[int, list[int]] = {}
    for j, p in enumerate(chain.parents):
        children.setdefault(p, []).append(j)

    def body(j: int, indent: str) -> str:
        T = chain.T_parent_joint[j]
        name = chain.joint_names[j]
        lines = [
            f'{indent}<body name="{name}" pos="{_f(T[:3, 3])}" quat="{_f(_quat(T[:3, :3]))}">',
            f'{indent}  <joint name="{name}" type="hinge" axis="{_f(chain.axes[j])}" limited="true"'
            f' range="{chain.q_lower[j]:.9g} {chain.q_upper[j]:.9g}" armature="{g.armature:.9g}"/>',
        ]
        lines += [indent + "  " + x for x in geoms_by_joint.get(j, [])]
        if not geoms_by_joint.get(j):  # keep a massless-free body: a tiny inertial
            lines.append(f'{indent}  <inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>')
        for k in children.get(j, []):
            lines.append(body(k, indent + "  "))
        lines.append(f"{indent}</body>")
        return "\n".join(lines)

    T_wb = make_transform(wc.robot.base.xyz, wc.robot.base.rpy)
    robot_xml = [f'<body name="robot_base" pos="{_f(T_wb[:3, 3])}" quat="{_f(_quat(T_wb[:3, :3]))}">']
    robot_xml += ["  " + x for x in geoms_by_joint.get(-1, [])]
    robot_xml += [body(k, "  ") for k in children.get(-1, [])]
    robot_xml.append("</body>")

    fixtures = []
    for fx in wc.fixtures:
        T = make_transform(fx.pose.xyz, fx.pose.rpy)
        fixtures.append(
            f'<geom name="fixture/{fx.name}" {_shape_xml(fx.shape, fx.size)} pos="{_f(T[:3, 3])}"'
            f' quat="{_f(_quat(T[:3, :3]))}" contype="{ENV_TYPE}" conaffinity="{ENV_AFF}" rgba="0.55 0.45 0.35 1"/>'
        )
    obstacles = []
    for k, ob in enumerate(spec.obstacles):
        obstacles.append(
            f'<body name="obstacle/{k}" mocap="true" pos="{_f(ob.xyz)}">'
            f'<geom name="obstacle/{k}" {_shape_xml(ob.shape, ob.size)} contype="{OBST_TYPE}"'
            f' conaffinity="{OBST_AFF}" rgba="0.8 0.2 0.2 1"/></body>'
        )
    actuators = [
        f'<position name="{n}" joint="{n}" kp="{g.kp:.9g}" kv="{g.kv:.9g}" ctrllimited="true"'
        f' ctrlrange="{chain.q_lower[j]:.9g} {chain.q_upper[j]:.9g}"/>'
        for j, n in enumerate(chain.joint_names)
    ]
    nl = "\n    "
    return f"""<mujoco model="toolaware">
  <compiler angle="radian" inertiafromgeom="true"/>
  <option timestep="{1.0 / spec.physics_hz:.9g}" gravity="0 0 0" integrator="implicitfast"/>
  <default><geom density="1000" friction="0.8 0.01 0.001"/></default>
  <worldbody>
    <light pos="0.5 0 3" dir="0 0 -1"/>
    {nl.join(fixtures)}
    {nl.join(robot_xml)}
    {nl.join(obstacles)}
  </worldbody>
  <actuator>
    {nl.join(actuators)}
  </actuator>
</mujoco>
"""
