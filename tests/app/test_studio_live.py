"""Handle-level tests of the Live panel against a stand-in of the runtime's LiveSim (docs/runtime.md):
buttons queue commands that reach the sim, the critic plot gets every tick, occupancy is drawn."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from app.studio.commands import CommandWorker
from app.studio.editor import WorkcellEditor
from app.studio.live_panel import LivePanel, occupancy_instances
from app.studio.scene import WorkcellScene, voxel_centres
from app.studio.status import StatusBar
from tests.app.test_studio_support import FakeLiveSim, viser_server_fixture  # noqa: F401
from toolaware_core.workcell import SceneObstacle, Workcell


@pytest.fixture
def live(
    viser_server: viser.ViserServer, tiny_workcell: Workcell
) -> Iterator[tuple[LivePanel, list[FakeLiveSim]]]:
    editor = WorkcellEditor(tiny_workcell)
    scene = WorkcellScene(viser_server)
    scene.render(tiny_workcell)
    made: list[FakeLiveSim] = []

    def factory(wc, scenario, bundle):  # type: ignore[no-untyped-def]
        made.append(FakeLiveSim(wc, scenario, bundle))
        return made[-1]

    tab = viser_server.gui.add_tab_group().add_tab("Live")
    panel = LivePanel(
        viser_server,
        tab,
        editor,
        scene,
        render_hz=5.0,
        sim_factory=factory,
        status=StatusBar(viser_server.gui),
    )
    yield panel, made
    panel.close()


def test_start_mode_toggle_and_plot(live: tuple[LivePanel, list[FakeLiveSim]]) -> None:
    panel, made = live
    panel.start_btn.value = True  # type: ignore[misc]  # a click (buttons fire on every assignment)
    assert panel.worker.idle()
    sim = made[0]
    assert sim.started and sim.mode == "protective"
    assert panel.start_btn.disabled and not panel.stop_btn.disabled
    panel.mode_group.value = "Engage"  # type: ignore[misc]
    assert panel.worker.idle() and sim.mode == "engage"
    assert "Engage" in panel.mode_md.content
    for _ in range(4):
        sim.step()
    assert panel.render_once()
    t, vb, vt, thr = panel.plot.data
    np.testing.assert_allclose(vb, [0.1, 0.2, 0.3, 0.4])  # every tick, not only rendered ones
    np.testing.assert_allclose(vt, [0.05, 0.1, 0.15, 0.2])
    np.testing.assert_allclose(t, (np.arange(1, 5) - 4) * sim.wc.dt)  # seconds before the newest sample
    assert np.all(thr == sim.wc.control.critic_threshold)
    assert "branch RL" in panel.status.content and "7.5 ms" in panel.status.content
    assert not panel.render_once()  # nothing new since the last frame
    panel.stop_btn.value = True  # type: ignore[misc]
    assert panel.worker.idle() and not sim.started
    assert not panel.start_btn.disabled and panel.stop_btn.disabled


def test_edits_reach_the_running_sim(live: tuple[LivePanel, list[FakeLiveSim]]) -> None:
    panel, made = live
    panel.start()
    assert panel.worker.idle()
    sim = made[0]
    assert panel.editor.set("tool.default.size", (0.05, 0.05, 0.1)).ok
    ob = SceneObstacle()
    assert panel.editor.apply(lambda w: __import__("dataclasses").replace(w, scene_obstacles=(ob,))).ok
    assert panel.worker.idle()
    assert sim.tool == panel.editor.workcell.tool.default and sim.obstacles == (ob,)
    # a workspace change needs a rebuild: Reset builds a new sim for the new cell
    assert panel.editor.set("workspace.resolution", 0.05).ok
    assert "Reset" in panel.error_md.content
    panel.reset()
    assert panel.worker.idle() and len(made) == 2 and made[1].wc.grid_shape == (12, 20, 12)
    assert made[1].started  # it was running, so it runs again


def test_target_gizmo_sets_base_frame_target(live: tuple[LivePanel, list[FakeLiveSim]]) -> None:
    panel, made = live
    panel.start()
    assert panel.worker.idle()
    T = np.eye(4)
    T[:3, 3] = (0.4, 0.1, 0.3)
    panel.set_target_world(T)
    assert panel.worker.idle()
    assert panel.scene.robot is not None
    expected = np.linalg.inv(panel.scene.robot.T_world_base) @ T
    np.testing.assert_allclose(made[0].targets[-1], expected)


def test_occupancy_instances_against_brute_force(tiny_workcell: Workcell) -> None:
    rng = np.random.default_rng(0)
    occ = rng.random(tiny_workcell.grid_shape).astype(np.float32)
    centres = voxel_centres(tiny_workcell)
    pos, col, p = occupancy_instances(centres, occ, min_p=0.7, max_n=10_000)
    brute = [(tuple(centres[n]), occ.reshape(-1)[n]) for n in range(occ.size) if occ.reshape(-1)[n] >= 0.7]
    assert len(pos) == len(brute)
    assert {tuple(x) for x in pos} == {b[0] for b in brute}
    i, j = np.argmin(p), np.argmax(p)
    assert col[j, 1] < col[i, 1]  # more probable -> redder (less green)
    pos5, _, p5 = occupancy_instances(centres, occ, min_p=0.0, max_n=5)
    np.testing.assert_allclose(np.sort(p5), np.sort(occ.reshape(-1))[-5:])


def test_command_worker_coalesces_and_survives_errors() -> None:
    errors: list[str] = []
    w = CommandWorker(on_error=errors.append)
    ran: list[int] = []
    import threading

    gate = threading.Event()
    w.put("block", lambda: None if gate.wait() else None)
    for i in range(5):
        w.put("target", lambda i=i: ran.append(i))  # type: ignore[misc]

    def boom() -> None:
        raise ZeroDivisionError("boom")

    w.put("boom", boom)
    gate.set()
    assert w.idle()
    assert ran == [4] and errors and "ZeroDivisionError" in errors[0]
    w.close()


def test_use_model_rebuilds_with_bundle(live: tuple[LivePanel, list[FakeLiveSim]], tmp_path: Path) -> None:
    panel, made = live
    panel.start()
    assert panel.worker.idle()
    bundle = tmp_path / "bundle.pt"
    panel.use_model(bundle)
    assert panel.worker.idle()
    assert len(made) == 2 and made[1].bundle == bundle and made[1].started and not made[0].started
    assert str(bundle) in panel.model_md.content


def test_geometry_is_throttled_but_plot_is_not(live: tuple[LivePanel, list[FakeLiveSim]]) -> None:
    panel, made = live
    panel.geometry_hz = 0.5  # at most one cloud/occupancy update per 2 s
    panel.start()
    assert panel.worker.idle()
    sim = made[0]
    for _ in range(3):
        sim.step()
        assert panel.render_once()
    assert panel.frames == 3 and panel.geometry_frames == 1
    assert len(panel.plot.data[0]) == 3
    assert panel.status_bar is not None
    assert "live frame 3 · occupancy frame 1 · critic samples 3" in panel.status_bar.content


def test_scene_stream_is_throttled_and_apart_from_the_gui_stream(
    live: tuple[LivePanel, list[FakeLiveSim]],
) -> None:
    """The critic plot and the status go on every frame; the robot, obstacles, cloud and occupancy at
    most at ``scene_hz`` (each scene update makes the browser redraw the 3D view)."""
    panel, made = live
    panel.scene_hz = panel.geometry_hz = 0.5  # at most one scene update per 2 s
    panel.start()
    assert panel.worker.idle()
    sim = made[0]
    for _ in range(3):
        sim.step()
        assert panel.render_once()
    assert panel.frames == 3 and panel.scene_frames == 1 and panel.geometry_frames == 1
    assert len(panel.plot.data[0]) == 3
    assert len(panel.render_ms) == 0  # only the render thread times its frames (none ran: sim stopped)


def test_cloud_and_occupancy_update_in_place(live: tuple[LivePanel, list[FakeLiveSim]]) -> None:
    """The cloud is one point-cloud node and the occupancy one batched mesh whose capacity never
    shrinks: updates change their buffers, the browser does not rebuild nodes or shaders."""
    panel, made = live
    panel.start()
    assert panel.worker.idle()
    sim = made[0]
    shape = sim.wc.grid_shape
    many = np.ones(shape, np.float32)
    few = np.zeros(shape, np.float32)
    few.reshape(-1)[:3] = 0.9
    handles = []
    for occ in (many, few, many):
        panel._last_scene = panel._last_geometry = 0.0  # due now
        sim.step(occupancy=occ)
        assert panel.render_once()
        handles.append((panel._cloud_handle, panel._occ_handle, panel._occ_cap))
    assert all(h[0] is handles[0][0] for h in handles)
    assert all(h[1] is handles[0][1] and h[2] == handles[0][2] for h in handles)
    assert isinstance(panel._cloud_handle, viser.PointCloudHandle)
    k = int((np.asarray(panel._occ_handle.batched_scales) > 0).sum())
    assert k == min(many.size, 4000)
