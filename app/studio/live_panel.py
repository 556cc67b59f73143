"""The Live panel: start, stop and reset the MuJoCo loop, drag the EE target, switch Engage /
Protective, pick a scenario, and watch the point cloud, the predicted occupancy, the critic values,
the active branch and the latency.

Threads: the runtime (``toolaware_core.sim.LiveSim``) ticks in its own thread; GUI callbacks only queue
commands on a :class:`CommandWorker`; a render thread copies the latest snapshot to the browser: the
critic plot and status at ``render_hz`` (GUI-only updates), the robot, obstacles, cloud and occupancy
at ``scene_hz`` (each makes the browser redraw the 3D view). Critic samples of every control tick arrive through ``LiveSim.subscribe`` into a ring
buffer (an append, nothing else, on the sim thread).

With ``real`` options (``toolaware studio --robot indy ...``) the source is the real loop
(:class:`app.studio.real_source.RealSource`): the tab says that a REAL robot is connected and whether
it is a dry run, scenarios are refused, and the render thread is the operator's heartbeat of the
dead-man rule (:meth:`LivePanel._keepalive`: only while a browser is connected).
"""

from __future__ import annotations

import collections
import dataclasses
import importlib
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import viser
import viser.transforms as vtf

from app.studio.commands import CommandWorker
from app.studio.editor import WorkcellEditor
from app.studio.scene import WorkcellScene, voxel_centres
from app.studio.status import StatusBar
from toolaware_core.workcell import Workcell

if TYPE_CHECKING:
    from app.service.real_session import RealSessionOptions

OCC_MIN_P = 0.2
"""Voxels with a predicted obstacle probability below this are not drawn."""
OCC_MAX_VOXELS = 4000
"""At most this many (the most probable) occupancy voxels are drawn per frame."""
CLOUD_MAX_POINTS = 2000
"""Cloud points drawn per frame (an even stride through the snapshot's cloud)."""
CLOUD_POINT_SIZE = 0.01
"""Size of the square drawn per cloud point [m]."""
CLOUD_COLOR = (60, 160, 200)
PLOT_SECONDS = 10.0
"""Length of the critic plot window [s]."""
STATUS_PERIOD_S = 0.1
"""The Live status text is rewritten at most this often [s] (markdown is costly to re-render)."""

_CUBE_V = np.array(
    [[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], dtype=np.float32
)
_CUBE_F = np.array(
    [
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
    ],
    dtype=np.uint32,
)  # fmt: skip


class LiveSimLike(Protocol):
    """The part of ``toolaware_core.sim.LiveSim`` the panel uses (docs/runtime.md)."""

    def subscribe(self, fn: Callable[[Any], None]) -> Callable[[], None]: ...
    def start(self) -> None: ...
    def stop(self) -> None: ...
    def reset(self, seed: int | None = None) -> None: ...
    def snapshot(self) -> Any: ...
    def set_target(self, T_base_target: np.ndarray) -> None: ...
    def set_mode(self, mode: str) -> None: ...
    def set_tool(self, tool: Any) -> None: ...
    def set_scenario(self, name: str, seed: int = 0) -> None: ...
    def set_scene_obstacles(self, obstacles: Any) -> None: ...


SimFactory = Callable[[Workcell, str, "Path | None"], LiveSimLike]
"""``factory(workcell, scenario, bundle_path) -> LiveSim``."""


def default_sim_factory(wc: Workcell, scenario: str, bundle: Path | None) -> LiveSimLike:
    """A real-time :class:`toolaware_core.sim.LiveSim` running the tool-aware controller."""
    sim_mod: Any = importlib.import_module("toolaware_core.sim")
    LiveSim, LiveSimConfig = sim_mod.LiveSim, sim_mod.LiveSimConfig
    names = {f.name for f in dataclasses.fields(LiveSimConfig)}
    kwargs: dict[str, Any] = {"controller": "ours", "scenario": scenario, "realtime": True}
    if bundle is not None:
        if "bundle" not in names:
            raise RuntimeError("this runtime's LiveSimConfig takes no model bundle")
        kwargs["bundle"] = str(bundle)
    sim: LiveSimLike = LiveSim(wc, LiveSimConfig(**kwargs))
    return sim


REAL_NO_SCENARIO = "(none: real robot)"
"""The only entry of the scenario dropdown when the source is a real robot."""


def runtime_scenarios() -> tuple[str, ...]:
    """Scenario names offered by the runtime (empty when it is not installed)."""
    try:
        from toolaware_core.sim.scenarios import scenario_names
    except ImportError:
        return ()
    return tuple(scenario_names())


def occupancy_instances(
    centres: np.ndarray, occupancy: np.ndarray, min_p: float = OCC_MIN_P, max_n: int = OCC_MAX_VOXELS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxels to draw: positions (K, 3) [m], colours (K, 3) uint8 (yellow p=min_p .. red p=1), p (K,).

    ``centres``: (nx*ny*nz, 3) voxel centres (x-major, as :func:`voxel_centres`); ``occupancy``:
    (nx, ny, nz) probabilities. Keeps the ``max_n`` most probable voxels with p >= ``min_p``.
    """
    p = np.asarray(occupancy, dtype=np.float32).reshape(-1)
    idx = np.flatnonzero(p >= min_p)
    if len(idx) > max_n:
        idx = idx[np.argsort(p[idx])[-max_n:]]
    pk = p[idx]
    s = np.clip((pk - min_p) / max(1e-6, 1.0 - min_p), 0.0, 1.0)[:, None]
    lo, hi = np.array([255, 220, 40], np.float32), np.array([220, 20, 20], np.float32)
    colors = (lo + s * (hi - lo)).astype(np.uint8)
    return centres[idx], colors, pk


class LivePanel:
    """Builds the Live tab; see the module docstring."""

    def __init__(
        self,
        server: viser.ViserServer,
        tab: Any,
        editor: WorkcellEditor,
        scene: WorkcellScene,
        *,
        render_hz: float = 30.0,
        geometry_hz: float = 15.0,
        scene_hz: float = 15.0,
        sim_factory: SimFactory | None = None,
        scenario: str | None = None,
        bundle: Path | None = None,
        status: StatusBar | None = None,
        real: RealSessionOptions | None = None,
    ) -> None:
        self.server = server
        self.real = real
        """The real robot the source drives (None: the simulation); see the module docstring."""
        self.heartbeats = 0
        """Operator heartbeats sent to a real loop (see :meth:`_keepalive`)."""
        self._fault_shown: BaseException | None = None
        self.editor = editor
        self.scene = scene
        self.status_bar = status
        self.render_hz = render_hz
        self.geometry_hz = geometry_hz
        """Rate of the cloud and occupancy updates [Hz] (sent with a scene update, so at most
        ``scene_hz``)."""
        self.scene_hz = scene_hz
        """Rate of the scene updates (robot, target, obstacles; cloud and occupancy at ``geometry_hz``
        at most) [Hz]: each one makes the browser redraw the 3D view. The critic plot and the status
        go at ``render_hz`` as GUI-only updates, which the browser applies without a redraw."""
        self._last_geometry = 0.0
        self._last_scene = 0.0
        self._target_shown: np.ndarray | None = None
        self.geometry_frames = 0
        """Cloud + occupancy updates pushed to the browser."""
        self.scene_frames = 0
        """Scene updates (robot, target, obstacles) pushed to the browser."""
        self.sim_factory = sim_factory or default_sim_factory
        self.bundle = bundle
        """Model bundle used live (None: the runtime's default)."""
        self.sim: LiveSimLike | None = None
        self._unsub: Callable[[], None] | None = None
        self._sim_workcell: Workcell | None = None
        self._running = False
        self.on_start: Callable[[], None] | None = None
        """Called (on the command thread) when the loop starts, e.g. to declutter the scene."""
        self._user_target = False
        self._mode = editor.workcell.control.mode
        n = int(PLOT_SECONDS * editor.workcell.control.rate_hz)
        self._samples: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=n)
        self._n_samples = 0
        self._latest: Any = None
        self._last_status = 0.0
        self._status_snap: Any = None  # the frame the status text shows
        self._last_snap: Any = None  # the frame last rendered (frames are compared by identity:
        # a real loop's final fault frame can carry the tick number of the frame before it)
        self._tick_clock: collections.deque[tuple[float, int]] = collections.deque(maxlen=60)
        self.frames = 0
        """Stream frames pushed to the browser (one per new snapshot)."""
        self.render_ms: collections.deque[float] = collections.deque(maxlen=2000)
        """Server time of each pushed frame [ms] (the render thread's work; the bench reads it)."""
        self.control_hz = 0.0
        """Control ticks per second of wall time, measured over the last ~2 s."""
        self._centres = voxel_centres(editor.workcell)
        self._occ_handle: Any = None
        self._occ_cap = 0
        self._occ_res = 0.0
        self._cloud_handle: Any = None
        self._ob_handles: dict[int, tuple[Any, Any, np.ndarray | None]] = {}
        self.worker = CommandWorker(on_error=self._show_error)
        scenarios = runtime_scenarios() or ("(runtime not installed)",)
        if real is not None:
            scenarios = (REAL_NO_SCENARIO,)
        with tab:
            if real is not None:
                from app.studio.real_source import describe_options

                self.real_md = server.gui.add_markdown(
                    f"{describe_options(real)}\n\nDead-man: the arm holds when no browser has been "
                    f"connected to this studio for {real.heartbeat_timeout_s:g} s, on a cloud older than "
                    "the workcell's limit, or on a fault. Scenarios and scene obstacles are simulated "
                    "only: they do not apply to the real cell."
                )
            self.status = server.gui.add_markdown("Stopped.")
            self.error_md = server.gui.add_markdown("")
            self.start_btn = server.gui.add_button("Start", icon=viser.Icon.PLAYER_PLAY, color="green")
            self.stop_btn = server.gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP)
            self.reset_btn = server.gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.mode_group = server.gui.add_button_group("Mode", ("Protective", "Engage"))
            self.mode_md = server.gui.add_markdown("")
            pick = (
                scenario
                if scenario in scenarios
                else ("pick_place" if "pick_place" in scenarios else scenarios[0])
            )
            self.scenario = server.gui.add_dropdown("Scenario", scenarios, initial_value=pick)
            self.scenario.disabled = real is not None
            self.show_cloud = server.gui.add_checkbox("Show point cloud", True)
            self.show_occ = server.gui.add_checkbox("Show predicted occupancy", True)
            self.plot = server.gui.add_uplot(
                # x = seconds before the newest sample, on a fixed axis [-PLOT_SECONDS, 0] (an
                # auto-ranged x axis drifts off the data as the window slides); two NaN samples
                # (gaps, nothing drawn) until data arrives
                data=(np.array([-PLOT_SECONDS, 0.0]),) + (np.full(2, np.nan),) * 3,
                series=(
                    {"label": "t - now [s]"},
                    {"label": "V_body", "stroke": "#1f77b4", "width": 2},
                    {"label": "V_tool", "stroke": "#ff7f0e", "width": 2},
                    {"label": "threshold", "stroke": "#888", "dash": (6.0, 4.0), "width": 1},
                ),
                title="Safety critic",
                scales={
                    "x": {"time": False, "auto": False, "range": [-PLOT_SECONDS, 0.0]},
                    "y": {"auto": False, "range": [0.0, 1.0]},
                },
                aspect=1.6,
            )
            self.model_md = server.gui.add_markdown(self._model_text())
        self.target = server.scene.add_transform_controls(
            "/live/target", scale=0.15, visible=False, depth_test=False
        )
        self._wire()
        editor.on_change(self._on_workcell_change)
        if not runtime_scenarios() and sim_factory is None:
            self.start_btn.disabled = self.reset_btn.disabled = True
            self.error_md.content = "The live runtime (`toolaware_core.sim`) is not installed in this build."
        self._update_mode_md()
        if real is not None and status is not None:
            status.set(
                robot=f"**REAL robot** {real.robot_ip} ({'dry run' if real.dry_run else 'STREAMING'}, stopped)"
            )
        if not self.start_btn.disabled:
            self._buttons()
        self._stop_render = threading.Event()
        self._render_thread = threading.Thread(target=self._render_loop, name="studio-render", daemon=True)
        self._render_thread.start()

    # -- wiring ---------------------------------------------------------------------------------
    def _wire(self) -> None:
        @self.start_btn.on_click
        def _(_: Any) -> None:
            self.start()

        @self.stop_btn.on_click
        def _(_: Any) -> None:
            self.stop()

        @self.reset_btn.on_click
        def _(_: Any) -> None:
            self.reset()

        @self.mode_group.on_click
        def _(_: Any) -> None:
            self.set_mode("engage" if self.mode_group.value == "Engage" else "protective")

        @self.scenario.on_update
        def _(_: Any) -> None:
            self.set_scenario(self.scenario.value)

        @self.target.on_update
        def _(_: Any) -> None:
            self._user_target = True
            T = np.eye(4)
            T[:3, :3] = vtf.SO3(np.asarray(self.target.wxyz)).as_matrix()
            T[:3, 3] = self.target.position
            self.set_target_world(T)

    def _show_error(self, msg: str) -> None:
        self.error_md.content = f"**Error** — {msg}"

    def _model_text(self) -> str:
        return (
            f"Model: `{self.bundle}`"
            if self.bundle is not None
            else "Model: the runtime's default for this workcell"
        )

    # -- commands (queued; the GUI thread never waits) -----------------------------------------
    def _ensure_sim(self) -> LiveSimLike:
        wc = self.editor.workcell
        if self.sim is None or self._sim_workcell is None or self._needs_rebuild(self._sim_workcell, wc):
            self._close_sim()
            self.error_md.content = "Building the live scene…"
            sim = self.sim_factory(wc, self.scenario.value, self.bundle)
            self._unsub = sim.subscribe(self._on_tick)
            sim.set_mode(self._mode)
            sim.set_tool(wc.tool.default)
            sim.set_scene_obstacles(wc.scene_obstacles)
            self.sim, self._sim_workcell = sim, wc
            self._centres = voxel_centres(wc)
            self._samples.clear()
            self._latest = None
            self.error_md.content = ""
        return self.sim

    @staticmethod
    def _needs_rebuild(a: Workcell, b: Workcell) -> bool:
        same = (a.robot, a.workspace, a.cameras, a.fixtures, a.control.rate_hz)
        return same != (b.robot, b.workspace, b.cameras, b.fixtures, b.control.rate_hz)

    def start(self) -> None:
        """Start (building it first if needed) the live loop."""

        def go() -> None:
            sim = self._ensure_sim()
            if self.real is not None:
                self.error_md.content = f"Connecting to the robot at `{self.real.robot_ip}`…"
            sim.start()
            self.error_md.content = ""
            self._fault_shown = None
            self._running = True
            self._buttons()
            self.target.visible = True
            if self.on_start is not None:
                self.on_start()

        self.worker.put("run", go)

    def stop(self) -> None:
        """Stop the live loop (the scene keeps the last frame)."""

        def go() -> None:
            if self.sim is not None:
                self.sim.stop()
            self._running = False
            self._buttons()
            self._robot_stopped()

        self.worker.put("run", go)

    def _robot_stopped(self) -> None:
        if self.real is not None and self.status_bar is not None and self._fault_shown is None:
            self.status_bar.set(robot=f"**REAL robot** {self.real.robot_ip} (stopped, driver closed)")

    def _buttons(self) -> None:
        """Start is offered while stopped, Stop while running."""
        self.start_btn.disabled = self._running
        self.stop_btn.disabled = not self._running

    def reset(self) -> None:
        """Reset the robot and the scenario (and rebuild the scene if the workcell changed)."""

        def go() -> None:
            was = self._running
            if self.sim is not None:
                self.sim.stop()
            self._running = False
            sim = self._ensure_sim()
            sim.reset()
            self._user_target = False
            self._samples.clear()
            if was:
                sim.start()
                self._running = True
            self._buttons()

        self.worker.put("run", go)

    def set_mode(self, mode: str) -> None:
        """``engage`` or ``protective``; takes effect on the runtime's next tick."""
        self._mode = mode  # type: ignore[assignment]
        self._update_mode_md()
        if self.sim is not None:
            sim = self.sim
            self.worker.put("mode", lambda: sim.set_mode(mode))

    def set_scenario(self, name: str) -> None:
        """Switch scenario (resets the robot); refused with a real robot."""
        if self.real is not None:
            if name != REAL_NO_SCENARIO:
                self.error_md.content = (
                    f"**Refused** — scenario {name!r}: scenarios are simulated; the real cell has none"
                )
            return
        if self.sim is not None:
            sim = self.sim
            self._user_target = False
            self.worker.put("scenario", lambda: sim.set_scenario(name))

    def set_target_world(self, T_world_target: np.ndarray) -> None:
        """Move the EE target to ``T_world_target`` (4, 4), world frame."""
        if self.sim is None or self.scene.robot is None:
            return
        T_base_target = np.linalg.inv(self.scene.robot.T_world_base) @ T_world_target
        sim = self.sim
        self.worker.put("target", lambda: sim.set_target(T_base_target))

    def use_model(self, bundle: Path) -> None:
        """Run ``bundle`` live from now on (rebuilds the live loop)."""

        def go() -> None:
            was = self._running
            self._close_sim()
            self.bundle = Path(bundle)
            self.model_md.content = self._model_text()
            if was:
                sim = self._ensure_sim()
                sim.start()
                self._running = True
            self._buttons()

        self.worker.put("run", go)

    def _update_mode_md(self) -> None:
        self.mode_md.content = (
            "Mode: **Engage** — the tool may touch; only the body is kept clear."
            if self._mode == "engage"
            else "Mode: **Protective** — body and tool are kept clear."
        )

    def _on_workcell_change(self, old: Workcell, new: Workcell) -> None:
        sim = self.sim
        if sim is None:
            return
        if new.tool.default != old.tool.default:
            self.worker.put("tool", lambda: sim.set_tool(new.tool.default))
        if new.scene_obstacles != old.scene_obstacles:
            self.worker.put("obstacles", lambda: sim.set_scene_obstacles(new.scene_obstacles))
        if self._sim_workcell is not None and self._needs_rebuild(self._sim_workcell, new):
            self.error_md.content = "The cell changed: press **Reset** to rebuild the live scene."

    # -- runtime thread -> ring buffer ----------------------------------------------------------
    def _on_tick(self, snap: Any) -> None:
        self._samples.append((float(snap.t), float(snap.v_body), float(snap.v_tool)))
        self._n_samples += 1
        self._latest = snap  # the render thread reads this without taking the runtime's lock

    # -- render thread --------------------------------------------------------------------------
    def _render_loop(self) -> None:
        period = 1.0 / self.render_hz
        nxt = time.monotonic()
        while not self._stop_render.is_set():
            try:
                self._keepalive()
                self._watch_source()
                t0 = time.perf_counter()
                if self.render_once():
                    self.render_ms.append((time.perf_counter() - t0) * 1e3)
            except Exception as e:  # keep rendering; show what went wrong
                self._show_error(f"render: {type(e).__name__}: {e}")
            nxt += period
            delay = nxt - time.monotonic()
            if delay < 0:
                nxt = time.monotonic()
                delay = 0.0
            self._stop_render.wait(delay)

    def clients_connected(self) -> int:
        """Browsers (viser websocket clients) connected now."""
        return len(self.server.get_clients())

    def _keepalive(self) -> None:
        """The operator heartbeat of a real loop, on every render-thread iteration (``render_hz``)
        while the loop runs and at least one browser is connected. With no browser (the last one
        closed its connection) or a stuck render thread no heartbeat goes out, and the loop holds
        after ``heartbeat_timeout_s`` (``deadman_heartbeat``) until one comes again."""
        beat = getattr(self.sim, "heartbeat", None)
        if beat is None or not self._running or self.clients_connected() == 0:
            return
        beat()
        self.heartbeats += 1

    def _watch_source(self) -> None:
        """A real loop that ended on a fault (driver closed): say so, offer Start again."""
        err = getattr(self.sim, "error", None)
        if err is None or err is self._fault_shown:
            return
        self._fault_shown = err
        self._running = False
        self._buttons()
        msg = f"{type(err).__name__}: {err}"
        self.error_md.content = (
            f"**FAULT** — the real loop stopped ({msg}); the arm was told to hold and the driver is "
            "closed. Start connects again."
        )
        if self.status_bar is not None:
            self.status_bar.set(robot=f"**REAL robot FAULT** ({msg})")

    def render_once(self) -> bool:
        """Push the latest snapshot to the browser; False when there is nothing new.

        Two streams, each coalesced into one atomic message batch: the GUI stream (critic plot,
        status, counters) on every call (``render_hz``), and the scene stream (robot pose, target,
        obstacles, and at ``geometry_hz`` the cloud and occupancy) at most at ``scene_hz``. The viser
        client applies a batch that touches only the GUI at once, but a batch that touches the 3D
        scene on its next animation frame, and every such frame redraws the whole scene: keeping the
        scene stream at a rate the browser can draw leaves it idle time, so the GUI stream and GUI
        edits are not queued behind frames (docs/studio.md, "Measuring it")."""
        if self.sim is None:
            return False
        snap = self._latest
        if snap is None or snap is self._last_snap:
            if snap is not None and self._status_snap is not snap:
                self._update_status(snap, time.monotonic())  # the last frame came within a status period
            return False
        self._last_snap = snap
        now = time.monotonic()
        self._tick_clock.append((now, int(snap.tick)))
        t0, k0 = self._tick_clock[0]
        if now - t0 > 0.2:
            self.control_hz = (int(snap.tick) - k0) / (now - t0)
        if self._tick_clock and now - self._tick_clock[0][0] > 2.0:
            self._tick_clock.popleft()
        self.frames += 1
        if now - self._last_scene >= 1.0 / self.scene_hz - 1e-3:
            self._last_scene = now
            self.scene_frames += 1
            with self.server.atomic():
                self.scene.set_robot_q(np.asarray(snap.q))
                if not self._user_target and self.scene.robot is not None and snap.T_base_target is not None:
                    T = self.scene.robot.T_world_base @ np.asarray(snap.T_base_target)
                    self._set_target_pose(T)
                if now - self._last_geometry >= 1.0 / self.geometry_hz - 1e-3:
                    self._last_geometry = now
                    self.geometry_frames += 1
                    self._draw_cloud(snap.points)
                    self._draw_occupancy(snap.occupancy)
                self._draw_obstacles(getattr(snap, "obstacles", ()))
            self.server.flush()  # its own websocket batch, not merged with the GUI batch below
        thr = self.editor.workcell.control.critic_threshold
        samples = list(self._samples)
        with self.server.atomic():
            if samples:
                a = np.asarray(samples, dtype=np.float64)
                self.plot.data = (a[:, 0] - a[-1, 0], a[:, 1], a[:, 2], np.full(len(a), thr))
            self._update_status(snap, now)
            if self.status_bar is not None:
                self.status_bar.set(
                    live=f"live frame {self.frames} · occupancy frame {self.geometry_frames} · "
                    f"critic samples {self._n_samples}"
                )
        return True

    def _set_target_pose(self, T_world_target: np.ndarray) -> None:
        """Move the target gizmo to the scenario's target; nothing is sent when it did not move."""
        pos = np.round(T_world_target[:3, 3], 6)
        wxyz = np.round(vtf.SO3.from_matrix(T_world_target[:3, :3]).wxyz, 6)
        if self._target_shown is not None and np.array_equal(self._target_shown, np.r_[pos, wxyz]):
            return
        self._target_shown = np.r_[pos, wxyz]
        self.target.position = pos
        self.target.wxyz = wxyz

    def _update_status(self, snap: Any, now: float) -> None:
        """The Live status text (and the status line's robot part), at most every STATUS_PERIOD_S."""
        if now - self._last_status < STATUS_PERIOD_S:
            return
        self._last_status = now
        self._status_snap = snap
        self.status.content = self._status_text(snap)
        if self.real is not None and self.status_bar is not None and self._running:
            self.status_bar.set(robot=self._robot_status(snap))

    def _robot_status(self, snap: Any) -> str:
        """The status line's robot part: a real robot is connected, dry run or not, why it holds."""
        assert self.real is not None
        run = "dry run" if self.real.dry_run else "STREAMING"
        hold = f" · HOLD ({snap.hold_reason})" if snap.hold else ""
        return f"**REAL robot** {self.real.robot_ip} ({run}){hold}"

    def _status_text(self, snap: Any) -> str:
        timings = dict(getattr(snap, "timings", {}) or {})
        total = timings.get("total_ms", float("nan"))
        hold = f" · HOLD ({snap.fault})" if snap.hold else ""
        dist = float(snap.min_distance)
        dist_txt = f" · min dist {dist:.3f} m" if np.isfinite(dist) else ""
        return (
            f"**{'Running' if self._running else 'Stopped'}** · {snap.scenario} ({snap.phase}) · "
            f"t {snap.t:.1f} s · **branch {str(snap.branch).upper()}**{hold}\n\n"
            f"control {self.control_hz:.1f} Hz · latency {total:.1f} ms · V_body {snap.v_body:.2f} · "
            f"V_tool {snap.v_tool:.2f}{dist_txt} · {snap.outcome}"
        )

    def _draw_occupancy(self, occupancy: Any) -> None:
        """Update the occupancy cubes in place; the node is re-created only when its capacity (a power
        of two >= the voxel count, never shrinking) must grow, so the browser keeps its buffers and
        shader."""
        occ = None if occupancy is None else np.asarray(occupancy)
        if not self.show_occ.value or occ is None or occ.size != len(self._centres):
            if self._occ_handle is not None:
                self._occ_handle.visible = False
            return
        pos, col, p = occupancy_instances(self._centres, occ)
        # grow-only capacity: re-creating the node makes the browser compile its shader again
        cap = max(self._occ_cap, 256, 1 << max(0, int(len(pos) - 1).bit_length()))
        k = len(pos)
        P = np.zeros((cap, 3), np.float32)
        P[:k] = pos
        P[k:] = self._centres[0]
        C = np.zeros((cap, 3), np.uint8)
        C[:k] = col
        S = np.zeros(cap, np.float32)
        S[:k] = 1.0
        A = np.zeros(cap, np.float32)
        A[:k] = 0.25 + 0.6 * p
        res = self.editor.workcell.workspace.resolution * 0.9
        h = self._occ_handle
        if h is None or self._occ_cap != cap or self._occ_res != res:
            if h is not None:
                h.remove()
            self._occ_handle = self.server.scene.add_batched_meshes_simple(
                "/live/occupancy",
                _CUBE_V * res,
                _CUBE_F,
                batched_wxyzs=np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (cap, 1)),
                batched_positions=P,
                batched_scales=S,
                batched_colors=C,
                batched_opacities=A,
                opacity=1.0,
                lod="off",
                cast_shadow=False,
                receive_shadow=False,
            )
            self._occ_cap, self._occ_res = cap, res
            return
        h.batched_positions = P
        h.batched_scales = S
        h.batched_colors = C
        h.batched_opacities = A
        h.visible = True

    def _draw_obstacles(self, obstacles: Any) -> None:
        """Ground-truth obstacles of the running scenario (translucent), moved in place every frame."""
        obstacles = tuple(obstacles or ())
        for i, ob in enumerate(obstacles):
            T = np.asarray(ob.T_world_obstacle)
            key = (ob.shape, tuple(ob.size))
            h = self._ob_handles.get(i)
            if h is None or h[0] != key:
                if h is not None:
                    h[1].remove()
                name = f"/live/obstacles/{i}"
                node: Any
                if ob.shape == "box":
                    node = self.server.scene.add_box(name, (200, 40, 40), ob.size, opacity=0.6)
                else:
                    node = self.server.scene.add_cylinder(
                        name, ob.size[0] / 2, ob.size[2], (200, 40, 40), opacity=0.6
                    )
                self._ob_handles[i] = h = (key, node, None)
            pose = np.round(T[:3, :4], 6)
            if h[2] is not None and np.array_equal(h[2], pose):
                continue  # not moving: nothing to resend
            self._ob_handles[i] = (key, h[1], pose)
            h[1].position = T[:3, 3]
            h[1].wxyz = vtf.SO3.from_matrix(T[:3, :3]).wxyz
        for i in [k for k in self._ob_handles if k >= len(obstacles)]:
            self._ob_handles.pop(i)[1].remove()

    def _draw_cloud(self, points: Any) -> None:
        """The camera cloud as a point cloud of one colour (one vertex per point), updated in place.

        At most CLOUD_MAX_POINTS points (an even stride through the snapshot's cloud). Points cost the
        browser a vertex each; the cubes drawn before cost 12 triangles each, most of a frame on
        software WebGL (docs/studio.md, "Measuring it")."""
        pts = None if points is None else np.asarray(points, np.float32)
        if not self.show_cloud.value or pts is None or len(pts) == 0:
            if self._cloud_handle is not None:
                self._cloud_handle.visible = False
            return
        if len(pts) > CLOUD_MAX_POINTS:
            idx = (np.arange(CLOUD_MAX_POINTS) * (len(pts) / CLOUD_MAX_POINTS)).astype(np.int64)
            pts = pts[idx]
        pts = np.ascontiguousarray(pts)
        if self._cloud_handle is None:
            self._cloud_handle = self.server.scene.add_point_cloud(
                "/live/cloud",
                pts,
                colors=CLOUD_COLOR,
                point_size=CLOUD_POINT_SIZE,
                point_shape="square",
            )
            return
        self._cloud_handle.points = pts
        if not self._cloud_handle.visible:
            self._cloud_handle.visible = True

    # -- teardown -------------------------------------------------------------------------------
    def _close_sim(self) -> None:
        if self._unsub is not None:
            self._unsub()
            self._unsub = None
        if self.sim is not None:
            self.sim.stop()
        self.sim = None
        self._running = False

    def close(self) -> None:
        """Stop rendering, the command worker and the live loop."""
        self._stop_render.set()
        self._render_thread.join(2.0)
        self.worker.close()
        self._close_sim()
