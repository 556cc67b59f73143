"""SimWorld: the MuJoCo scene of a workcell, stepped under position control, with its depth camera.

The robot's joints follow position targets through the servos of :mod:`toolaware_core.sim.scene`;
mocap obstacles follow their scripts; the camera renders at its own rate. Ground truth for the
benchmark: body contacts, tool contacts, and the clearance of robot and tool to obstacles and
fixtures (``mj_geomDistance``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from toolaware_core.control.inputs import ObstacleState
from toolaware_core.errors import ToolawareError
from toolaware_core.robot.chain import KinematicChain, load_chain
from toolaware_core.sim.camera import RayBackend, SimDepthCamera
from toolaware_core.sim.obstacles import ScriptedObstacle
from toolaware_core.sim.scene import ObstacleGeom, SceneSpec, ServoGains, build_mjcf, tool_geom_pose
from toolaware_core.workcell.schema import CameraConfig, ToolBox, Workcell


@dataclass(frozen=True)
class Contacts:
    """Contacts of one instant."""

    body: bool
    """A robot link touches an obstacle or a fixture."""
    tool: bool
    """The tool box touches an obstacle or a fixture."""


class SimWorld:
    """MuJoCo physics of one workcell.

    Args:
        workcell: the cell.
        obstacles: scripted obstacles (the workcell's ``scene_obstacles`` are added to them).
        tool_box: the tool on the flange (default: ``workcell.tool.default``).
        physics_hz: physics rate [Hz], at least 500.
        camera_backend: ``mujoco`` (mj_multiRay, measured faster here) or ``warp``.
        camera_decimation: render every k-th pixel along rows and columns (same field of view).
        camera: name of the workcell camera to simulate (default: the first).
        seed: camera noise seed.
        chain: the robot's kinematic chain (default: loaded from the workcell).
    """

    def __init__(
        self,
        workcell: Workcell,
        obstacles: tuple[ScriptedObstacle, ...] = (),
        *,
        tool_box: ToolBox | None = None,
        physics_hz: float = 500.0,
        camera_backend: RayBackend = "mujoco",
        camera: str | None = None,
        seed: int = 0,
        chain: KinematicChain | None = None,
        gains: ServoGains | None = None,
        camera_noise: bool = True,
        camera_decimation: int = 1,
    ) -> None:
        import mujoco

        if physics_hz < 500:
            raise ToolawareError(f"physics_hz: got {physics_hz}; allowed: >= 500 Hz")
        self._mj = mujoco
        self.workcell = workcell
        self.chain = chain or load_chain(workcell)
        self.tool_box = tool_box or workcell.tool.default
        scene_obs = tuple(ScriptedObstacle.from_scene_obstacle(o) for o in workcell.scene_obstacles)
        self.obstacles: tuple[ScriptedObstacle, ...] = tuple(obstacles) + scene_obs
        spec = SceneSpec(
            workcell,
            self.tool_box,
            tuple(ObstacleGeom(o.shape, o.size, tuple(o.position(0.0))) for o in self.obstacles),  # type: ignore[misc]
            physics_hz,
            gains or ServoGains(),
        )
        self.mjcf = build_mjcf(spec, self.chain)
        self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.qadr = np.array(
            [
                m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]
                for n in self.chain.joint_names
            ]
        )
        self.vadr = np.array(
            [m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in self.chain.joint_names]
        )
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(m.ngeom)]
        self.robot_geoms = [g for g, n in enumerate(names) if n.startswith("robot/")]
        self.tool_geom = names.index("tool")
        self.env_geoms = [g for g, n in enumerate(names) if n.startswith(("fixture/", "obstacle/"))]
        self.obstacle_geoms = [g for g, n in enumerate(names) if n.startswith("obstacle/")]
        self.mocap_ids = [
            int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"obstacle/{k}")])
            for k in range(len(self.obstacles))
        ]
        cams = {c.name: c for c in workcell.cameras}
        cam_name = camera or workcell.cameras[0].name
        if cam_name not in cams:
            raise ToolawareError(f"camera: got {cam_name!r}; allowed: {sorted(cams)}")
        self.camera = SimDepthCamera(m, decimated(cams[cam_name], camera_decimation), camera_backend, seed)
        self.camera_noise = camera_noise
        self.physics_dt = float(m.opt.timestep)
        self.T_world_base = self.chain.T_world_base
        self.reset()

    # ------------------------------------------------------------------ state
    @property
    def t(self) -> float:
        """Simulation time [s]."""
        return float(self.data.time)

    @property
    def q(self) -> np.ndarray:
        """(nq,) joint positions [rad]."""
        return np.array(self.data.qpos[self.qadr])

    @property
    def dq(self) -> np.ndarray:
        """(nq,) joint speeds [rad/s]."""
        return np.array(self.data.qvel[self.vadr])

    def reset(self, q0: np.ndarray | None = None) -> None:
        """Time 0, the robot at rest at q0 (default: home), obstacles at their start."""
        mj = self._mj
        mj.mj_resetData(self.model, self.data)
        q0 = self.chain.q_home if q0 is None else np.asarray(q0, float)
        self.data.qpos[self.qadr] = q0
        self.data.ctrl[:] = q0
        self._place_obstacles(0.0)
        mj.mj_forward(self.model, self.data)
        self.step_contacts = Contacts(False, False)

    def _place_obstacles(self, t: float) -> None:
        for k, ob in enumerate(self.obstacles):
            self.data.mocap_pos[self.mocap_ids[k]] = ob.position(t)

    def step(self, q_des: np.ndarray, duration: float) -> float:
        """Hold the position targets q_des (nq,) [rad] for ``duration`` [s] of physics; returns wall ms."""
        t0 = time.perf_counter()
        self.data.ctrl[:] = np.asarray(q_des, float)
        n = max(1, int(round(duration / self.physics_dt)))
        body = tool = False
        for _ in range(n):
            self._place_obstacles(self.t + self.physics_dt)
            self._mj.mj_step(self.model, self.data)
            if self.data.ncon:
                c = self.contacts()
                body, tool = body or c.body, tool or c.tool
        self.step_contacts = Contacts(body, tool)
        return (time.perf_counter() - t0) * 1e3

    # ------------------------------------------------------------------ geometry
    def T_base_ee(self, q: np.ndarray | None = None) -> np.ndarray:
        """(4, 4) flange pose in the base frame at q (default: the current joints)."""
        return self.chain.link_pose(self.q if q is None else q, self.chain.ee_frame)

    def T_world_ee(self) -> np.ndarray:
        """(4, 4) flange pose in the world."""
        return self.T_world_base @ self.T_base_ee()

    def set_tool(self, tool_box: ToolBox) -> None:
        """Resize and move the tool geom (takes effect at once, also for the camera)."""
        m, g = self.model, self.tool_geom
        _, pos = tool_geom_pose(self.chain, tool_box)
        half = np.asarray(tool_box.size) / 2
        m.geom_size[g] = half
        m.geom_pos[g] = pos
        m.geom_rbound[g] = float(np.linalg.norm(half))
        m.geom_aabb[g] = np.concatenate([np.zeros(3), half])
        self.tool_box = tool_box
        self._mj.mj_forward(m, self.data)
        self.camera.refresh_geom(g)

    def obstacle_states(self) -> tuple[ObstacleState, ...]:
        """Ground-truth obstacle states now."""
        return tuple(ob.state(self.t) for ob in self.obstacles)

    def contacts(self) -> Contacts:
        """Which of robot body and tool touch the environment now (penetration >= 0)."""
        body = tool = False
        robot, env = set(self.robot_geoms), set(self.env_geoms)
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if c.dist > 0:
                continue
            pair = {int(c.geom1), int(c.geom2)}
            if not pair & env:
                continue
            if pair & robot:
                body = True
            if self.tool_geom in pair:
                tool = True
        return Contacts(body, tool)

    def clearance(
        self, distmax: float = 0.5, include_tool: bool = True, obstacles_only: bool = True
    ) -> float:
        """Smallest signed distance [m] from robot (and tool) geoms to obstacles (and fixtures), capped at distmax."""
        mj = self._mj
        geoms = self.robot_geoms + ([self.tool_geom] if include_tool else [])
        targets = self.obstacle_geoms if obstacles_only else self.env_geoms
        best = distmax
        for a in geoms:
            for b in targets:
                best = min(best, float(mj.mj_geomDistance(self.model, self.data, a, b, distmax, None)))
        return best

    # ------------------------------------------------------------------ camera
    def render(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(depth (H, W) [m], points (M, 3) world [m], camera wall time [ms]) of the current state."""
        t0 = time.perf_counter()
        depth = self.camera.depth(self.data, noise=self.camera_noise)
        pts = self.camera.points(depth)
        return depth, pts, (time.perf_counter() - t0) * 1e3


def decimated(cam: CameraConfig, k: int) -> CameraConfig:
    """The same camera at 1/k of the resolution along each axis (intrinsics scaled)."""
    if k < 1 or int(k) != k:
        raise ToolawareError(f"camera_decimation: got {k!r}; allowed: an integer >= 1")
    if k == 1:
        return cam
    w, h = cam.resolution
    intr = None
    if cam.intrinsics is not None:
        fx, fy, cx, cy = cam.intrinsics
        intr = (fx / k, fy / k, (cx + 0.5) / k - 0.5, (cy + 0.5) / k - 0.5)
    return dataclasses.replace(cam, resolution=(max(1, w // k), max(1, h // k)), intrinsics=intr)


def model_summary(world: SimWorld) -> dict[str, Any]:
    """Counts of the compiled scene (for tests and logs)."""
    m = world.model
    return {"nbody": int(m.nbody), "ngeom": int(m.ngeom), "nu": int(m.nu), "nmocap": int(m.nmocap)}
