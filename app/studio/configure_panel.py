"""The Configure panel: every part of the workcell editable by field and by gizmo.

Fields and gizmos never change the workcell themselves: they ask the :class:`WorkcellEditor`, which
refuses invalid edits (the message appears under the field and the last valid workcell stays).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.studio.editor import EditResult, WorkcellEditor
from app.studio.presets import TOOL_PRESETS
from app.studio.scene import WorkcellScene, rpy_from_wxyz, workspace_corner_points, wxyz_from_rpy
from app.studio.status import StatusBar
from app.studio.widgets import Binder
from toolaware_core.errors import WorkcellError
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.workcell import Pose, SceneObstacle, Workcell
from toolaware_core.workcell.summary import WORKCELLS_DIR

V3 = tuple[float, float, float]


def _r(v: Any, nd: int = 4) -> Any:
    """Round floats (and tuples of floats) for display in number fields."""
    if isinstance(v, tuple):
        return tuple(round(float(x), nd) for x in v)
    return round(float(v), nd)


def _deg(v: tuple[float, ...]) -> V3:
    return tuple(round(math.degrees(x), 2) for x in v)  # type: ignore[return-value]


def _rad(v: tuple[float, ...]) -> V3:
    return tuple(math.radians(x) for x in v)  # type: ignore[return-value]


def table_top_z(wc: Workcell) -> float:
    """Height of the top of the fixture named ``table`` [m] (0 without a table)."""
    for f in wc.fixtures:
        if f.name == "table":
            return f.pose.xyz[2] + f.size[2] / 2
    return 0.0


def click_on_table(wc: Workcell, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
    """Where a view ray hits the table-top plane, (3,) world [m]; None if it misses or points away."""
    z = table_top_z(wc)
    if abs(direction[2]) < 1e-9:
        return None
    t = (z - origin[2]) / direction[2]
    if t <= 0:
        return None
    return origin + t * direction


class ConfigurePanel:
    """Builds the Configure tab and the gizmos; see the module docstring."""

    def __init__(
        self,
        server: viser.ViserServer,
        tab: Any,
        editor: WorkcellEditor,
        scene: WorkcellScene,
        workcells_dir: Path = WORKCELLS_DIR,
        status: StatusBar | None = None,
    ) -> None:
        self.workcells_dir = Path(workcells_dir)
        """Folder where Save writes and Load reads workcell YAML files."""
        self.server = server
        self.editor = editor
        self.scene = scene
        self.binder = Binder(editor)
        # the redrawn scene and the synced fields leave at once, not at viser's next send window
        self.binder.after_edit = server.flush
        self.gizmos: dict[str, viser.TransformControlsHandle] = {}
        self.selected_obstacle = 0
        self.cam_index = 0
        """Index of the camera the Camera fields and gizmo edit."""
        self.add_shape = "off"
        self.obstacles_locked = ""
        """Why obstacle placement is off (empty: it is on); see :meth:`lock_obstacles`."""
        self.status = status if status is not None else StatusBar(server.gui)
        with tab:
            self._build_file()
            self._build_workspace()
            self._build_camera()
            self._build_tool()
            self._build_ranges()
            self._build_obstacles()
        self._build_gizmos()
        server.scene.on_click()(self._on_scene_click)
        editor.on_change(lambda _old, new: self.refresh(new))
        self.refresh(editor.workcell)

    # -- GUI ------------------------------------------------------------------------------------
    def _build_file(self) -> None:
        gui = self.server.gui
        self.binder.folder = "file"
        with gui.add_folder("File and history"):
            self.gizmos_cb = gui.add_checkbox("Show edit gizmos", True)
            self.undo_btn = gui.add_button("Undo", icon=viser.Icon.ARROW_BACK_UP)
            self.redo_btn = gui.add_button("Redo", icon=viser.Icon.ARROW_FORWARD_UP)
            err = self.binder.error_box(gui)
            self.binder.bind(gui.add_text("Cell name", ""), lambda w: w.name, lambda v: {"name": v}, err)
            self.save_name = gui.add_text("Save as (workcells/)", self._default_save_name())
            self.save_btn = gui.add_button("Save YAML", icon=viser.Icon.DEVICE_FLOPPY)
            self.load_choice = gui.add_dropdown("Load", self._yaml_files() or ("(none)",))
            self.load_btn = gui.add_button("Load YAML", icon=viser.Icon.FOLDER_OPEN)
            self.file_msg = err

        @self.gizmos_cb.on_update
        def _(_: Any) -> None:
            for g in self.gizmos.values():
                g.visible = bool(self.gizmos_cb.value)

        @self.undo_btn.on_click
        def _(_: Any) -> None:
            self.editor.undo()

        @self.redo_btn.on_click
        def _(_: Any) -> None:
            self.editor.redo()

        @self.save_btn.on_click
        def _(e: Any) -> None:
            self.save(self.save_name.value, client=e.client)

        @self.load_btn.on_click
        def _(_: Any) -> None:
            self.load(self.workcells_dir / self.load_choice.value)

    def _build_workspace(self) -> None:
        gui, bind = self.server.gui, self.binder.bind
        self.binder.folder = "workspace"
        with gui.add_folder("Workspace and grid"):
            err = self.binder.error_box(gui)
            bind(
                gui.add_vector3("Centre [m]", (0.0, 0.0, 0.0), step=0.01),
                lambda w: _r(w.workspace.pose.xyz),
                lambda v: {"workspace.pose.xyz": v},
                err,
            )
            bind(
                gui.add_vector3("Size [m]", (1.0, 1.0, 1.0), min=(0.01,) * 3, step=0.01),
                lambda w: _r(w.workspace.size),
                lambda v: {"workspace.size": v},
                err,
            )
            self.res_slider = bind(
                gui.add_slider("Resolution [m]", min=0.01, max=0.2, step=0.005, initial_value=0.05),
                lambda w: _r(w.workspace.resolution),
                lambda v: {"workspace.resolution": v},
                err,
            )
            self.res_number = bind(
                gui.add_number("Resolution (exact) [m]", 0.05, min=0.001, step=0.001),
                lambda w: _r(w.workspace.resolution),
                lambda v: {"workspace.resolution": v},
                err,
            )
            self.grid_md = gui.add_markdown("")
            self.ws_err = err
            self.lattice_cb = gui.add_checkbox("Show voxel lattice", True)

        @self.lattice_cb.on_update
        def _(_: Any) -> None:
            self.scene.set_lattice_visible(bool(self.lattice_cb.value))

    def _build_camera(self) -> None:
        gui, bind = self.server.gui, self.binder.bind
        self.binder.folder = "camera"
        with gui.add_folder("Camera"):
            names = tuple(c.name for c in self.editor.workcell.cameras)
            self.cam_select = gui.add_dropdown("Edit camera", names, initial_value=names[0])
            err = self.binder.error_box(gui)
            bind(
                gui.add_vector3("Position [m]", (0.0, 0.0, 0.0), step=0.01),
                lambda w: _r(self._cam(w).pose.xyz),
                lambda v: {f"cameras[{self.cam_index}].pose.xyz": v},
                err,
            )
            bind(
                gui.add_vector3("Roll pitch yaw [deg]", (0.0, 0.0, 0.0), step=0.5),
                lambda w: _deg(self._cam(w).pose.rpy),
                lambda v: {f"cameras[{self.cam_index}].pose.rpy": _rad(v)},
                err,
            )
            bind(
                gui.add_vector2("Field of view [deg]", (87.0, 58.0), min=(1.0, 1.0), max=(179.0, 179.0)),
                lambda w: _r(self._cam(w).fov_deg, 2),
                lambda v: {f"cameras[{self.cam_index}].fov_deg": v},
                err,
            )
            self.camera_err = err

        @self.cam_select.on_update
        def _(_: Any) -> None:
            if self.binder._syncing:
                return
            names = [c.name for c in self.editor.workcell.cameras]
            if self.cam_select.value in names:
                self.cam_index = names.index(self.cam_select.value)
                self.binder.sync(self.editor.workcell)
                self._place_gizmos(self.editor.workcell)

    def _build_tool(self) -> None:
        gui, bind = self.server.gui, self.binder.bind
        self.binder.folder = "tool"
        with gui.add_folder("Tool"):
            err = self.binder.error_box(gui)
            self.preset = gui.add_dropdown("Preset", ("custom", *TOOL_PRESETS))
            bind(
                gui.add_vector3("Box size [m]", (0.1, 0.1, 0.1), min=(0.001,) * 3, step=0.005),
                lambda w: _r(w.tool.default.size),
                lambda v: {"tool.default.size": v},
                err,
            )
            bind(
                gui.add_vector3("Box offset [m] (flange)", (0.0, 0.0, 0.0), step=0.005),
                lambda w: _r(w.tool.default.offset),
                lambda v: {"tool.default.offset": v},
                err,
            )
            self.tool_warn = gui.add_markdown("")
            with gui.add_folder("Training ranges (tool)", expand_by_default=False):
                for label, key in (
                    ("Size min [m]", "size_min"),
                    ("Size max [m]", "size_max"),
                    ("Offset min [m]", "offset_min"),
                    ("Offset max [m]", "offset_max"),
                ):
                    bind(
                        gui.add_vector3(label, (0.0, 0.0, 0.0), step=0.005),
                        functools.partial(lambda k, w: _r(getattr(w.tool, k)), key),
                        functools.partial(lambda k, v: {f"tool.{k}": v}, key),
                        err,
                    )
            self.tool_err = err

        @self.preset.on_update
        def _(_: Any) -> None:
            name = self.preset.value
            if name in TOOL_PRESETS:
                tb = TOOL_PRESETS[name]
                res = self.editor.set_many({"tool.default.size": tb.size, "tool.default.offset": tb.offset})
                self.binder.report(res, err)

    def _build_ranges(self) -> None:
        gui, bind = self.server.gui, self.binder.bind
        self.binder.folder = "ranges"
        with gui.add_folder("Training ranges", expand_by_default=False):
            err = self.binder.error_box(gui)
            bind(
                gui.add_vector3("Target min [m] (base)", (0.0, 0.0, 0.0), step=0.01),
                lambda w: _r(w.targets.position_min),
                lambda v: {"targets.position_min": v},
                err,
            )
            bind(
                gui.add_vector3("Target max [m] (base)", (0.0, 0.0, 0.0), step=0.01),
                lambda w: _r(w.targets.position_max),
                lambda v: {"targets.position_max": v},
                err,
            )
            bind(
                gui.add_vector2("Obstacle count (min, max)", (0, 3), step=1),
                lambda w: (w.obstacles.count_min, w.obstacles.count_max),
                lambda v: {"obstacles.count_min": int(v[0]), "obstacles.count_max": int(v[1])},
                err,
            )
            bind(
                gui.add_vector2("Obstacle speed [m/s]", (0.0, 0.5), step=0.05),
                lambda w: _r((w.obstacles.speed_min, w.obstacles.speed_max)),
                lambda v: {"obstacles.speed_min": v[0], "obstacles.speed_max": v[1]},
                err,
            )
            bind(
                gui.add_number("EE speed limit [m/s]", 0.5, min=0.01, step=0.05),
                lambda w: _r(w.limits.ee_speed),
                lambda v: {"limits.ee_speed": v},
                err,
            )

    def _build_obstacles(self) -> None:
        gui = self.server.gui
        self.binder.folder = "obstacles"
        with gui.add_folder("Obstacles (live scene)"):
            self.add_mode = gui.add_dropdown(
                "Click on table adds", ("off", "box", "cylinder"), initial_value="off"
            )
            self.obstacle_md = gui.add_markdown("")
            self.ob_select = gui.add_dropdown("Selected", ("(none)",))
            self.ob_size = gui.add_vector3("Size [m]", (0.1, 0.1, 0.3), min=(0.001,) * 3, step=0.01)
            self.ob_pos = gui.add_vector3("Centre [m]", (0.5, 0.3, 0.15), step=0.01)
            self.ob_vel = gui.add_vector3("Velocity [m/s]", (0.0, 0.0, 0.0), step=0.05)
            self.ob_remove = gui.add_button("Remove selected", color="red")
            self.ob_err = self.binder.error_box(gui)

        def field(name: str, fn: Any) -> None:
            handle = {"size": self.ob_size, "pose.xyz": self.ob_pos, "velocity": self.ob_vel}[name]
            self.binder.bind(
                handle,
                lambda w: (
                    fn(w.scene_obstacles[self.selected_obstacle]) if w.scene_obstacles else handle.value
                ),
                lambda v: (
                    {f"scene_obstacles[{self.selected_obstacle}].{name}": v}
                    if self.editor.workcell.scene_obstacles
                    else {}
                ),
                self.ob_err,
            )

        field("size", lambda o: _r(o.size))
        field("pose.xyz", lambda o: _r(o.pose.xyz))
        field("velocity", lambda o: _r(o.velocity))

        @self.add_mode.on_update
        def _(_: Any) -> None:
            self.add_shape = self.add_mode.value

        @self.ob_select.on_update
        def _(_: Any) -> None:
            if self.binder._syncing or self.ob_select.value == "(none)":
                return
            self.selected_obstacle = int(self.ob_select.value.split()[0][1:])
            self.binder.sync(self.editor.workcell)

        @self.ob_remove.on_click
        def _(_: Any) -> None:
            self.remove_obstacle(self.selected_obstacle)

    # -- gizmos ---------------------------------------------------------------------------------
    def _build_gizmos(self) -> None:
        sc = self.server.scene
        lo, hi = workspace_corner_points(self.editor.workcell)
        for key, p in (("ws_min", lo), ("ws_max", hi)):
            g = sc.add_transform_controls(
                f"/gizmos/{key}", scale=0.15, disable_rotations=True, position=p, depth_test=False
            )
            g.on_update(functools.partial(self._on_corner, key))
            self.gizmos[key] = g
        cam = self._cam(self.editor.workcell)
        g = sc.add_transform_controls(
            "/gizmos/camera", scale=0.2, position=cam.pose.xyz, wxyz=wxyz_from_rpy(cam.pose.rpy)
        )
        g.on_update(self._on_camera_gizmo)
        self.gizmos["camera"] = g
        g = sc.add_transform_controls(
            "/flange/tool_gizmo", scale=0.1, disable_rotations=True, depth_test=False
        )
        g.on_update(self._on_tool_gizmo)
        self.gizmos["tool"] = g

    def _cam(self, wc: Workcell) -> Any:
        """The camera being edited (the first one if the selection no longer exists)."""
        if self.cam_index >= len(wc.cameras):
            self.cam_index = 0
        return wc.cameras[self.cam_index]

    def _on_corner(self, key: str, event: Any) -> None:
        if event.phase != "end":
            return
        self.move_corner(key, np.asarray(event.target.position, dtype=np.float64))

    def move_corner(self, key: str, p_world: np.ndarray) -> EditResult:
        """Move one workspace corner (``ws_min`` or ``ws_max``) to ``p_world`` [m], snapping the size to
        whole voxels and keeping the opposite corner fixed (computed in the box frame, so a rotated
        workspace keeps its orientation)."""
        ws = self.editor.workcell.workspace
        T = make_transform(ws.pose.xyz, ws.pose.rpy)
        R, c = T[:3, :3], T[:3, 3]
        half = np.asarray(ws.size) / 2
        p_local = R.T @ (np.asarray(p_world, dtype=np.float64) - c)
        r = ws.resolution
        if key == "ws_min":
            anchor, raw, sign = half, half - p_local, -1.0
        else:
            anchor, raw, sign = -half, p_local + half, 1.0
        size = np.array([max(r, round(max(float(s), 0.0) / r) * r) for s in raw])
        centre = c + R @ (anchor + sign * size / 2)
        res = self.editor.set_many(
            {"workspace.size": _r(tuple(size), 6), "workspace.pose.xyz": _r(tuple(centre), 6)}
        )
        self.binder.report(res, self.ws_err)
        self._place_gizmos(self.editor.workcell)
        return res

    def _on_camera_gizmo(self, event: Any) -> None:
        if event.phase != "end":
            return
        g = event.target
        self.move_camera(np.asarray(g.position), np.asarray(g.wxyz))

    def move_camera(self, position: np.ndarray, wxyz: np.ndarray) -> EditResult:
        """Set the selected camera's pose from a gizmo pose (world frame [m], unit quaternion)."""
        res = self.editor.set_many(
            {
                f"cameras[{self.cam_index}].pose.xyz": _r(tuple(position), 5),
                f"cameras[{self.cam_index}].pose.rpy": _r(rpy_from_wxyz(wxyz), 5),
            }
        )
        self.binder.report(res, self.camera_err)
        self._place_gizmos(self.editor.workcell)
        return res

    def _on_tool_gizmo(self, event: Any) -> None:
        if event.phase != "end":
            return
        self.move_tool(np.asarray(event.target.position))

    def move_tool(self, offset: np.ndarray) -> EditResult:
        """Set the tool box centre to ``offset`` in the flange frame [m]."""
        res = self.editor.set("tool.default.offset", _r(tuple(offset), 4))
        self.binder.report(res, self.tool_err)
        self._place_gizmos(self.editor.workcell)
        return res

    def _place_gizmos(self, wc: Workcell) -> None:
        lo, hi = workspace_corner_points(wc)
        self.gizmos["ws_min"].position = lo
        self.gizmos["ws_max"].position = hi
        cam = self._cam(wc)
        self.gizmos["camera"].position = cam.pose.xyz
        self.gizmos["camera"].wxyz = wxyz_from_rpy(cam.pose.rpy)
        self.gizmos["tool"].position = wc.tool.default.offset
        for i, ob in enumerate(wc.scene_obstacles):
            key = f"ob{i}"
            if key not in self.gizmos:
                g = self.server.scene.add_transform_controls(
                    f"/gizmos/{key}",
                    scale=0.12,
                    disable_rotations=True,
                    depth_test=False,
                    visible=bool(self.gizmos_cb.value),
                )
                g.on_update(functools.partial(self._on_obstacle_gizmo, i))
                self.gizmos[key] = g
            self.gizmos[key].position = ob.pose.xyz
        for key in [k for k in self.gizmos if k.startswith("ob")]:
            if int(key[2:]) >= len(wc.scene_obstacles):
                self.gizmos.pop(key).remove()

    # -- obstacles ------------------------------------------------------------------------------
    def _on_scene_click(self, event: Any) -> None:
        if self.add_shape == "off" or event.ray_origin is None or event.ray_direction is None:
            return
        hit = click_on_table(
            self.editor.workcell, np.asarray(event.ray_origin), np.asarray(event.ray_direction)
        )
        if hit is None:
            self.ob_err.content = "**Refused** — the click did not hit the table plane"
            return
        self.add_obstacle(self.add_shape, hit)

    def lock_obstacles(self, reason: str) -> None:
        """Turn obstacle placement off (a real robot: scene obstacles do not apply), showing ``reason``."""
        self.obstacles_locked = reason
        self.add_mode.value = "off"  # type: ignore[misc]
        self.add_shape = "off"
        self.add_mode.disabled = True
        self.obstacle_md.content = f"**Off** — {reason}"

    def add_obstacle(self, shape: str, at_world: np.ndarray) -> EditResult:
        """Add a ``box`` or ``cylinder`` standing on the table at ``at_world`` (x, y used) [m]."""
        if self.obstacles_locked:
            res = EditResult(False, "scene_obstacles", f"refused: {self.obstacles_locked}")
            self.binder.report(res, self.ob_err)
            return res
        wc = self.editor.workcell
        size: V3 = (0.1, 0.1, 0.3)
        z = table_top_z(wc) + size[2] / 2
        try:
            ob = SceneObstacle(shape, Pose(_r((float(at_world[0]), float(at_world[1]), z))), size)  # type: ignore[arg-type]
        except WorkcellError as e:
            res = EditResult(False, e.field, str(e))
        else:
            res = self.editor.apply(
                lambda w: dataclasses.replace(w, scene_obstacles=(*w.scene_obstacles, ob))
            )
        if res.ok:
            self.selected_obstacle = len(self.editor.workcell.scene_obstacles) - 1
            self.refresh(self.editor.workcell)
        self.binder.report(res, self.ob_err)
        return res

    def remove_obstacle(self, i: int) -> EditResult:
        """Remove scene obstacle ``i``."""
        obs = self.editor.workcell.scene_obstacles
        if not 0 <= i < len(obs):
            return EditResult(False, "scene_obstacles", f"no obstacle {i} (there are {len(obs)})")
        res = self.editor.apply(lambda w: dataclasses.replace(w, scene_obstacles=obs[:i] + obs[i + 1 :]))
        self.selected_obstacle = max(
            0, min(self.selected_obstacle, len(self.editor.workcell.scene_obstacles) - 1)
        )
        self.refresh(self.editor.workcell)
        return res

    def _on_obstacle_gizmo(self, i: int, event: Any) -> None:
        if event.phase != "end":
            return
        self.selected_obstacle = i
        res = self.editor.set(f"scene_obstacles[{i}].pose.xyz", _r(tuple(event.target.position), 4))
        self.binder.report(res, self.ob_err)
        self._place_gizmos(self.editor.workcell)

    def _ob_label(self, i: int) -> str:
        ob = self.editor.workcell.scene_obstacles[i]
        return f"#{i} {ob.shape}"

    # -- files ----------------------------------------------------------------------------------
    def _yaml_files(self) -> tuple[str, ...]:
        return tuple(sorted(p.name for p in self.workcells_dir.glob("*.yaml")))

    def _default_save_name(self) -> str:
        p = self.editor.path
        return p.name if p is not None else "my_cell.yaml"

    def save(self, name: str, *, overwrite: bool = False, client: Any = None) -> EditResult:
        """Save to ``workcells/<name>``; an existing file is only replaced after a confirmation."""
        name = name.strip()
        if not name.endswith(".yaml") or "/" in name or "\\" in name or name.startswith("."):
            res = EditResult(False, "file", f"file: got {name!r}; allowed: a plain file name ending in .yaml")
            self.binder.report(res, self.file_msg)
            return res
        path = self.workcells_dir / name
        if path.exists() and not overwrite:
            if client is not None:
                self._confirm_overwrite(client, name)
            res = EditResult(False, "file", f"{name} exists: confirm to overwrite it")
            self.binder.report(res, self.file_msg)
            return res
        try:
            self.editor.save(path, overwrite=overwrite)
        except WorkcellError as e:
            res = EditResult(False, e.field, str(e))
            self.binder.report(res, self.file_msg)
            return res
        self.file_msg.content = f"Saved `workcells/{name}`"
        self.load_choice.options = self._yaml_files()
        return EditResult(True)

    def _confirm_overwrite(self, client: Any, name: str) -> None:
        with client.gui.add_modal(f"Overwrite workcells/{name}?") as modal:
            client.gui.add_markdown(f"`workcells/{name}` exists. Replace it with the current workcell?")
            yes = client.gui.add_button("Overwrite", color="red")
            no = client.gui.add_button("Cancel")

        @yes.on_click
        def _(_: Any) -> None:
            modal.close()
            self.save(name, overwrite=True)

        @no.on_click
        def _(_: Any) -> None:
            modal.close()
            self.file_msg.content = "Not saved (the existing file is unchanged)"

    def load(self, path: Path) -> EditResult:
        """Load a workcell YAML (undoable); a bad file is refused and nothing changes."""
        res = self.editor.load(path)
        self.binder.report(res, self.file_msg)
        if res.ok:
            self.save_name.value = path.name  # type: ignore[misc]
            self.file_msg.content = f"Loaded `{path.name}`"
        return res

    # -- refresh --------------------------------------------------------------------------------
    def refresh(self, wc: Workcell) -> None:
        """Redraw the scene and write ``wc`` into every field and gizmo."""
        self.scene.render(wc)
        if self.selected_obstacle >= len(wc.scene_obstacles):
            self.selected_obstacle = max(0, len(wc.scene_obstacles) - 1)
        self.binder._syncing = True
        try:
            cams = tuple(c.name for c in wc.cameras)
            if tuple(self.cam_select.options) != cams:
                self.cam_select.options = cams
            self.cam_select.value = cams[min(self.cam_index, len(cams) - 1)]  # type: ignore[misc]
            labels = tuple(self._ob_label(i) for i in range(len(wc.scene_obstacles))) or ("(none)",)
            self.ob_select.options = labels
            self.ob_select.value = labels[self.selected_obstacle] if wc.scene_obstacles else "(none)"  # type: ignore[misc]
        finally:
            self.binder._syncing = False
        self.binder.sync(wc)
        self._place_gizmos(wc)
        nx, ny, nz = wc.grid_shape
        self.grid_md.content = f"Grid **{nx} × {ny} × {nz}** = {nx * ny * nz:,} voxels"
        self.obstacle_md.content = (
            f"**Off** — {self.obstacles_locked}"
            if self.obstacles_locked
            else f"{len(wc.scene_obstacles)} obstacle(s). Pick a shape above, then click on the table."
        )
        tr, tb = wc.tool, wc.tool.default
        outside = any(s < a or s > b for s, a, b in zip(tb.size, tr.size_min, tr.size_max, strict=True))
        self.tool_warn.content = (
            "⚠ The tool box is outside the training size range: widen the range and retrain."
            if outside
            else ""
        )
        self.undo_btn.disabled = not self.editor.can_undo
        self.redo_btn.disabled = not self.editor.can_redo
        self.status.set(workcell=f"**{wc.name}**", rev=f"rev {self.editor.revision}")
