"""Handle-level tests of the Configure panel: a GUI value fires its callback and changes the
workcell; an invalid value is refused, shown next to the field, and the last valid workcell stays."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import viser.transforms as vtf

from app.studio.configure_panel import ConfigurePanel, click_on_table, table_top_z
from app.studio.presets import TOOL_PRESETS
from app.studio.scene import rpy_from_wxyz, voxel_centres, workspace_corner_points, wxyz_from_rpy
from tests.app.test_studio_support import configure_fixture, viser_server_fixture  # noqa: F401
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.workcell import Pose, load_workcell


def test_resolution_slider_changes_grid(configure: ConfigurePanel) -> None:
    slider = configure.binder.fields["workspace/Resolution [m]"]
    slider.value = 0.05
    wc = configure.editor.workcell
    assert wc.workspace.resolution == 0.05 and wc.grid_shape == (12, 20, 12)
    assert "12 × 20 × 12" in configure.grid_md.content and "2,880" in configure.grid_md.content
    # the exact-number field follows the slider
    assert configure.binder.fields["workspace/Resolution (exact) [m]"].value == 0.05


def test_invalid_resolution_refused_with_message(configure: ConfigurePanel) -> None:
    before = configure.editor.workcell
    field = configure.binder.fields["workspace/Resolution (exact) [m]"]
    field.value = 0.07
    assert configure.editor.workcell == before
    assert field.value == before.workspace.resolution  # the field shows the last valid value again
    assert "Refused" in configure.ws_err.content and "workspace.resolution" in configure.ws_err.content


def test_camera_fields_and_refusal(configure: ConfigurePanel) -> None:
    pos = configure.binder.fields["camera/Position [m]"]
    rpy = configure.binder.fields["camera/Roll pitch yaw [deg]"]
    x, y, z = pos.value
    pos.value = (x + 0.05, y, z)
    assert math.isclose(configure.editor.workcell.cameras[0].pose.xyz[0], x + 0.05, abs_tol=1e-9)
    before = configure.editor.workcell
    rpy.value = (0.0, 0.0, 0.0)  # looks straight down from beside the table: misses the workspace
    assert configure.editor.workcell == before
    assert "cameras[0].pose" in configure.camera_err.content
    # the camera gizmo writes the same fields (rpy from the gizmo quaternion)
    cam = before.cameras[0]
    res = configure.move_camera(np.array(cam.pose.xyz) + [0.0, 0.02, 0.0], wxyz_from_rpy(cam.pose.rpy))
    assert res.ok
    got = configure.editor.workcell.cameras[0].pose
    assert math.isclose(got.xyz[1], cam.pose.xyz[1] + 0.02, abs_tol=1e-6)
    np.testing.assert_allclose(
        make_transform((0, 0, 0), got.rpy), make_transform((0, 0, 0), cam.pose.rpy), atol=1e-4
    )


def test_tool_preset_and_gizmo(configure: ConfigurePanel) -> None:
    configure.preset.value = "vacuum cup"  # type: ignore[misc]
    tb = configure.editor.workcell.tool.default
    assert tb == TOOL_PRESETS["vacuum cup"]
    assert configure.binder.fields["tool/Box size [m]"].value == TOOL_PRESETS["vacuum cup"].size
    assert configure.move_tool(np.array([0.01, 0.0, 0.06])).ok
    assert configure.editor.workcell.tool.default.offset == (0.01, 0.0, 0.06)
    size = configure.binder.fields["tool/Box size [m]"]
    size.value = (0.05, -0.1, 0.1)
    assert configure.editor.workcell.tool.default.offset == (0.01, 0.0, 0.06)
    assert "tool.default.size" in configure.tool_err.content


def test_tool_outside_training_range_warns(configure: ConfigurePanel) -> None:
    configure.binder.fields["tool/Box size [m]"].value = (0.03, 0.03, 0.3)  # taller than size_max 0.22
    assert "outside the training size range" in configure.tool_warn.content


def test_workspace_corner_gizmo_snaps_to_voxels(configure: ConfigurePanel) -> None:
    wc = configure.editor.workcell  # 0.6 x 1.0 x 0.6 m at 0.1 m, centre (0.5, 0, 0.3)
    lo, hi = workspace_corner_points(wc)
    np.testing.assert_allclose(lo, [0.2, -0.5, 0.0]) and np.testing.assert_allclose(hi, [0.8, 0.5, 0.6])
    assert configure.move_corner("ws_max", np.array([0.93, 0.5, 0.6])).ok
    ws = configure.editor.workcell.workspace
    # 0.73 m snaps to 0.7 m; the min corner stays at x = 0.2
    np.testing.assert_allclose(ws.size, (0.7, 1.0, 0.6), atol=1e-9)
    np.testing.assert_allclose(ws.pose.xyz, (0.55, 0.0, 0.3), atol=1e-9)
    assert ws.grid_shape == (7, 10, 6)
    # dragging the min corner past the max corner does not flip the box: the size floors at one voxel
    assert configure.move_corner("ws_min", np.array([2.0, -0.5, 0.0])).ok
    assert configure.editor.workcell.workspace.size[0] == 0.1


def test_corner_gizmo_on_rotated_workspace(configure: ConfigurePanel) -> None:
    yaw = math.pi / 2
    assert configure.editor.set("workspace.pose.rpy", (0.0, 0.0, yaw)).ok
    wc = configure.editor.workcell
    lo, hi = workspace_corner_points(wc)
    # box x axis = world y: growing the box along its x by 0.2 m moves the max corner +0.2 in world y
    assert configure.move_corner("ws_max", hi + np.array([0.0, 0.2, 0.0])).ok
    ws = configure.editor.workcell.workspace
    np.testing.assert_allclose(ws.size, (0.8, 1.0, 0.6), atol=1e-9)
    lo2, _ = workspace_corner_points(configure.editor.workcell)
    np.testing.assert_allclose(lo2, lo, atol=1e-9)  # the opposite corner stayed


def test_undo_redo_buttons(configure: ConfigurePanel) -> None:
    start = configure.editor.workcell
    configure.binder.fields["ranges/EE speed limit [m/s]"].value = 0.3
    assert configure.editor.workcell.limits.ee_speed == 0.3 and not configure.undo_btn.disabled
    configure.editor.undo()
    assert configure.editor.workcell == start
    assert configure.binder.fields["ranges/EE speed limit [m/s]"].value == start.limits.ee_speed
    configure.editor.redo()
    assert configure.binder.fields["ranges/EE speed limit [m/s]"].value == 0.3


def test_click_adds_obstacle_on_table_and_fields_edit_it(configure: ConfigurePanel) -> None:
    wc = configure.editor.workcell
    top = table_top_z(wc)
    assert math.isclose(top, 0.0, abs_tol=1e-9)  # table centre z -0.025, height 0.05
    hit = click_on_table(wc, np.array([0.5, 0.3, 2.0]), np.array([0.0, 0.0, -1.0]))
    assert hit is not None and np.allclose(hit, [0.5, 0.3, 0.0])
    assert click_on_table(wc, np.array([0.5, 0.3, 2.0]), np.array([0.0, 0.0, 1.0])) is None
    assert configure.add_obstacle("cylinder", hit).ok
    obs = configure.editor.workcell.scene_obstacles
    assert len(obs) == 1 and obs[0].shape == "cylinder"
    assert np.allclose(obs[0].pose.xyz, (0.5, 0.3, 0.15))  # stands on the table: z = 0.3 / 2
    configure.ob_vel.value = (0.0, -0.2, 0.0)  # type: ignore[misc]
    assert configure.editor.workcell.scene_obstacles[0].velocity == (0.0, -0.2, 0.0)
    configure.ob_size.value = (0.1, 0.2, 0.3)  # type: ignore[misc]  # a cylinder needs equal diameters: refused
    assert configure.editor.workcell.scene_obstacles[0].size == (0.1, 0.1, 0.3)
    assert "scene_obstacles[0].size" in configure.ob_err.content
    assert configure.add_obstacle("box", np.array([0.4, -0.3, 0.0])).ok
    assert configure.ob_select.value == "#1 box"
    assert configure.remove_obstacle(0).ok
    assert [o.shape for o in configure.editor.workcell.scene_obstacles] == ["box"]


def test_save_confirm_and_load(configure: ConfigurePanel, tmp_path: Path) -> None:
    assert configure.save("cell.yaml").ok
    assert load_workcell(tmp_path / "cell.yaml") == configure.editor.workcell
    configure.binder.fields["ranges/EE speed limit [m/s]"].value = 0.2
    res = configure.save("cell.yaml")  # exists: not overwritten without confirmation
    assert not res.ok and "confirm" in res.message
    assert load_workcell(tmp_path / "cell.yaml").limits.ee_speed != 0.2
    assert configure.save("cell.yaml", overwrite=True).ok
    assert load_workcell(tmp_path / "cell.yaml").limits.ee_speed == 0.2
    assert not configure.save("../escape.yaml").ok and not (tmp_path.parent / "escape.yaml").exists()
    configure.binder.fields["ranges/EE speed limit [m/s]"].value = 0.4
    assert configure.load(tmp_path / "cell.yaml").ok
    assert configure.editor.workcell.limits.ee_speed == 0.2


def test_scene_helpers_against_numpy(configure: ConfigurePanel) -> None:
    wc = configure.editor.workcell
    pts = voxel_centres(wc)
    assert pts.shape == (6 * 10 * 6, 3)
    # first voxel centre: corner + res/2 (hand-computed for centre (0.5, 0, 0.3), size (0.6, 1, 0.6))
    np.testing.assert_allclose(pts[0], [0.25, -0.45, 0.05], atol=1e-6)
    np.testing.assert_allclose(pts[-1], [0.75, 0.45, 0.55], atol=1e-6)
    rpy = (0.3, -0.4, 1.2)
    np.testing.assert_allclose(rpy_from_wxyz(wxyz_from_rpy(rpy)), rpy, atol=1e-9)


def test_second_camera_is_editable(configure: ConfigurePanel) -> None:
    wc = configure.editor.workcell
    cam1 = dataclasses.replace(
        wc.cameras[0], name="second", pose=Pose((0.5, 1.05, 0.65), (-1.9757, 0.0, math.pi))
    )
    assert configure.editor.apply(lambda w: dataclasses.replace(w, cameras=(w.cameras[0], cam1))).ok
    assert configure.cam_select.options == (wc.cameras[0].name, "second")
    configure.cam_select.value = "second"  # type: ignore[misc]
    pos = configure.binder.fields["camera/Position [m]"]
    assert pos.value == (0.5, 1.05, 0.65)
    pos.value = (0.55, 1.05, 0.65)
    cams = configure.editor.workcell.cameras
    assert cams[1].pose.xyz == (0.55, 1.05, 0.65) and cams[0].pose == wc.cameras[0].pose
    np.testing.assert_allclose(configure.gizmos["camera"].position, (0.55, 1.05, 0.65))


def test_gizmo_and_lattice_toggles(configure: ConfigurePanel) -> None:
    configure.gizmos_cb.value = False  # type: ignore[misc]
    assert configure.add_obstacle("box", np.array([0.5, 0.2, 0.0])).ok
    assert configure.gizmos and not any(g.visible for g in configure.gizmos.values())
    configure.gizmos_cb.value = True  # type: ignore[misc]
    assert all(g.visible for g in configure.gizmos.values())
    configure.lattice_cb.value = False  # type: ignore[misc]
    assert not configure.scene.lattice_visible


def test_robot_pose_moves_the_flange_and_tool(configure: ConfigurePanel) -> None:
    sc = configure.scene
    assert sc.robot is not None
    q = sc.robot.q_home + np.array([0.3, -0.2, 0.1, 0.0, 0.2, 0.0])
    sc.set_robot_q(q)
    T = sc.robot.T_world_base @ sc.robot.fk(q)
    flange = sc._handles["flange"]
    np.testing.assert_allclose(flange.position, T[:3, 3], atol=1e-6)
    np.testing.assert_allclose(vtf.SO3(np.asarray(flange.wxyz)).as_matrix(), T[:3, :3], atol=1e-6)
