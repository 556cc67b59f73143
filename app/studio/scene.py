"""Draws a workcell in a viser scene: robot, fixtures, workspace box and voxel lattice, cameras,
the tool box on the flange, and the user-placed obstacles.

:class:`WorkcellScene` redraws only the parts whose configuration changed, so dragging a camera does
not resend the robot. Scene tree names are stable (``/workspace``, ``/cameras/<name>``,
``/flange/tool``, ``/obstacles/<i>``) so panels can attach gizmos next to them.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf

from toolaware_core.geometry.transforms import make_transform
from toolaware_core.robot import RobotModel, load_robot
from toolaware_core.workcell import Pose, Workcell, resolve_urdf_path

TABLE_COLOR = (170, 150, 120)
WORKSPACE_COLOR = (40, 120, 255)
LATTICE_COLOR = (110, 160, 255)
TOOL_COLOR = (255, 150, 30)
OBSTACLE_COLOR = (220, 60, 60)
CAMERA_COLOR = (30, 30, 30)
LATTICE_MAX_POINTS = 60_000
"""Above this many voxels the lattice is subsampled (drawing only) to keep the browser fluid."""


def wxyz_from_rpy(rpy: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of URDF roll-pitch-yaw [rad]."""
    return vtf.SO3.from_matrix(make_transform((0, 0, 0), rpy)[:3, :3]).wxyz


def rpy_from_wxyz(wxyz: tuple[float, float, float, float] | np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw [rad] of a unit quaternion (w, x, y, z)."""
    from toolaware_core.geometry.transforms import matrix_to_rpy

    R = vtf.SO3(np.asarray(wxyz, dtype=np.float64)).as_matrix()
    r = matrix_to_rpy(R)
    return (float(r[0]), float(r[1]), float(r[2]))


def voxel_centres(wc: Workcell) -> np.ndarray:
    """Centres of every voxel of the workspace, (nx*ny*nz, 3) float32, world frame [m], x-major."""
    ws = wc.workspace
    axes = [
        -s / 2 + (np.arange(n) + 0.5) * ws.resolution for s, n in zip(ws.size, ws.grid_shape, strict=True)
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    T = make_transform(ws.pose.xyz, ws.pose.rpy)
    return (grid @ T[:3, :3].T + T[:3, 3]).astype(np.float32)


def workspace_corner_points(wc: Workcell) -> tuple[np.ndarray, np.ndarray]:
    """(min corner, max corner) of the workspace box in the world frame [m] (box-local -size/2, +size/2)."""
    ws = wc.workspace
    T = make_transform(ws.pose.xyz, ws.pose.rpy)
    half = np.asarray(ws.size) / 2
    return T[:3, :3] @ -half + T[:3, 3], T[:3, :3] @ half + T[:3, 3]


def flange_pose_world(wc: Workcell, robot: RobotModel, q: np.ndarray | None = None) -> np.ndarray:
    """T_world_flange (4, 4) at ``q`` (default: home) [m]."""
    qq = robot.q_home if q is None else q
    return robot.T_world_base @ robot.fk(qq)


def _pose_kwargs(pose: Pose) -> dict[str, Any]:
    return {"position": np.asarray(pose.xyz, dtype=np.float64), "wxyz": wxyz_from_rpy(pose.rpy)}


class WorkcellScene:
    """The static scene of one workcell, kept in sync with :meth:`render`."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.robot: RobotModel | None = None
        """The robot of the last rendered workcell (pinocchio model)."""
        self.urdf: Any = None
        """The ViserUrdf of the robot (collision geometry)."""
        self._last: Workcell | None = None
        self._handles: dict[str, Any] = {}
        self._q_shown: np.ndarray | None = None
        self.lattice_visible = True
        """Whether the voxel lattice points are drawn."""
        server.scene.set_up_direction("+z")
        self.ground = server.scene.add_grid(
            "/ground", width=2.4, height=2.4, cell_size=0.1, position=(0.5, 0.0, -0.051)
        )
        """The floor grid (hidden while the live loop runs: a large grid is costly on software WebGL)."""

    def render(self, wc: Workcell) -> None:
        """Draw ``wc``; only parts whose configuration changed since the last call are resent."""
        last = self._last
        with self.server.atomic():
            robot_changed = (
                last is None or last.robot != wc.robot or resolve_urdf_path(last) != resolve_urdf_path(wc)
            )
            if robot_changed:
                self._draw_robot(wc)
            if last is None or last.fixtures != wc.fixtures:
                self._draw_fixtures(wc)
            if last is None or last.workspace != wc.workspace:
                self._draw_workspace(wc)
            if last is None or last.cameras != wc.cameras:
                self._draw_cameras(wc, last)
            if robot_changed or last is None or last.tool.default != wc.tool.default:
                self._draw_tool(wc, robot_changed)
            if last is None or last.scene_obstacles != wc.scene_obstacles:
                self._draw_obstacles(wc, last)
        self._last = wc

    # -- parts -----------------------------------------------------------------------------------
    def _draw_robot(self, wc: Workcell) -> None:
        from viser.extras import ViserUrdf

        self.robot = load_robot(wc)
        if self.urdf is not None:
            with warnings.catch_warnings():  # ViserUrdf removes children after their parents
                warnings.simplefilter("ignore", UserWarning)
                self.urdf.remove()
        T = self.robot.T_world_base
        self.server.scene.add_frame(
            "/robot", show_axes=False, position=T[:3, 3], wxyz=vtf.SO3.from_matrix(T[:3, :3]).wxyz
        )
        with warnings.catch_warnings():  # yourdfpy calls a deprecated trimesh API internally
            warnings.simplefilter("ignore", DeprecationWarning)
            self.urdf = ViserUrdf(
                self.server,
                Path(self.robot.urdf_path),
                root_node_name="/robot",
                load_meshes=False,
                load_collision_meshes=True,
                collision_mesh_color_override=(0.75, 0.78, 0.82, 1.0),
            )
        self._q_shown = None
        self.set_robot_q(self.robot.q_home)

    def set_robot_q(self, q: np.ndarray) -> None:
        """Pose the robot and the tool box at joint configuration ``q`` (nq,) [rad]."""
        if self.robot is None or self.urdf is None:
            return
        q = np.asarray(q, dtype=np.float64)
        if (
            self._q_shown is not None
            and self._q_shown.shape == q.shape
            and np.all(np.abs(q - self._q_shown) < 1e-6)
        ):
            return  # unchanged (a holding robot): nothing to resend
        self._q_shown = q.copy()
        names = self.urdf.get_actuated_joint_names()
        by_name = dict(zip(self.robot.joint_names, np.asarray(q, dtype=np.float64), strict=True))
        self.urdf.update_cfg(np.array([by_name.get(n, 0.0) for n in names]))
        T = self.robot.T_world_base @ self.robot.fk(np.asarray(q, dtype=np.float64))
        flange = self._handles.get("flange")
        if flange is not None:
            flange.position = T[:3, 3]
            flange.wxyz = vtf.SO3.from_matrix(T[:3, :3]).wxyz

    def _draw_fixtures(self, wc: Workcell) -> None:
        self.server.scene.remove_by_name("/fixtures")
        self.server.scene.add_frame("/fixtures", show_axes=False)
        for f in wc.fixtures:
            name = f"/fixtures/{f.name}"
            if f.shape == "box":
                self.server.scene.add_box(name, TABLE_COLOR, f.size, **_pose_kwargs(f.pose))
            else:
                self.server.scene.add_cylinder(
                    name, f.size[0] / 2, f.size[2], TABLE_COLOR, **_pose_kwargs(f.pose)
                )

    def _draw_workspace(self, wc: Workcell) -> None:
        ws = wc.workspace
        self.server.scene.add_box(
            "/workspace/box", WORKSPACE_COLOR, ws.size, wireframe=True, **_pose_kwargs(ws.pose)
        )
        pts = voxel_centres(wc)
        if len(pts) > LATTICE_MAX_POINTS:
            pts = pts[:: int(math.ceil(len(pts) / LATTICE_MAX_POINTS))]
        self._handles["lattice"] = self.server.scene.add_point_cloud(
            "/workspace/lattice",
            pts,
            LATTICE_COLOR,
            point_size=min(0.012, ws.resolution * 0.25),
            point_shape="circle",
            visible=self.lattice_visible,
        )

    def set_lattice_visible(self, visible: bool) -> None:
        """Show or hide the voxel lattice."""
        self.lattice_visible = visible
        h = self._handles.get("lattice")
        if h is not None:
            h.visible = visible

    def _draw_cameras(self, wc: Workcell, last: Workcell | None) -> None:
        if last is not None:
            for c in last.cameras:
                if c.name not in {k.name for k in wc.cameras}:
                    self.server.scene.remove_by_name(f"/cameras/{c.name}")
        for c in wc.cameras:
            fx, fy, _, _ = c.focal_lengths()
            w, h = c.resolution
            vfov = 2 * math.atan(h / (2 * fy))
            self.server.scene.add_camera_frustum(
                f"/cameras/{c.name}",
                fov=vfov,
                aspect=(w / fx) / (h / fy),
                scale=0.15,
                thickness=0.005,
                color=CAMERA_COLOR,
                **_pose_kwargs(c.pose),
            )

    def _draw_tool(self, wc: Workcell, robot_changed: bool) -> None:
        assert self.robot is not None
        if robot_changed or "flange" not in self._handles:
            T = flange_pose_world(wc, self.robot)
            self._handles["flange"] = self.server.scene.add_frame(
                "/flange",
                axes_length=0.06,
                axes_radius=0.003,
                position=T[:3, 3],
                wxyz=vtf.SO3.from_matrix(T[:3, :3]).wxyz,
            )
        tb = wc.tool.default
        self.server.scene.add_box(
            "/flange/tool", TOOL_COLOR, tb.size, opacity=0.45, position=np.asarray(tb.offset)
        )

    def _draw_obstacles(self, wc: Workcell, last: Workcell | None) -> None:
        n_old = len(last.scene_obstacles) if last is not None else 0
        for i in range(len(wc.scene_obstacles), n_old):
            self.server.scene.remove_by_name(f"/obstacles/{i}")
        for i, ob in enumerate(wc.scene_obstacles):
            if last is not None and i < n_old and last.scene_obstacles[i] == ob:
                continue
            name = f"/obstacles/{i}"
            if ob.shape == "box":
                self.server.scene.add_box(name, OBSTACLE_COLOR, ob.size, **_pose_kwargs(ob.pose))
            else:
                self.server.scene.add_cylinder(
                    name, ob.size[0] / 2, ob.size[2], OBSTACLE_COLOR, **_pose_kwargs(ob.pose)
                )
