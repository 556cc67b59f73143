"""LiveSim: the simulated cell running in a background thread, with a thread-safe API.

The studio (viser) and the service (FastAPI) drive it: start / stop / reset, set_target, set_mode,
set_tool, set_scenario, set_scene_obstacles, snapshot(), subscribe(callback). Every public method
takes one lock; setters take effect at the next control tick. See ``docs/runtime.md``.

Modes: lock-step (``realtime=False``, the paper's evaluation setting: physics waits for the
controller, then advances one period) and real-time (``realtime=True``: while the controller computes,
physics keeps running on the previous command, so a late command is applied late; the loop sleeps to
keep simulated time in step with the wall clock).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toolaware_core.control.inputs import Controller, ModeName
from toolaware_core.errors import ToolawareError
from toolaware_core.sim.camera import RayBackend
from toolaware_core.sim.loop import SimLoop, SimSnapshot
from toolaware_core.sim.scenarios import make_scenario
from toolaware_core.subscribers import Subscribers
from toolaware_core.workcell.schema import SceneObstacle, ToolBox, Workcell

Callback = Callable[[SimSnapshot], None]


@dataclass(frozen=True)
class LiveSimConfig:
    """Options of :class:`LiveSim`."""

    controller: str = "ours"
    """Registered controller name (``ours``, ``ik``, ``apf``, ``mppi`` ...)."""
    controller_options: dict[str, Any] = field(default_factory=dict)
    """Keyword options for the controller factory."""
    bundle: str | None = None
    """Model bundle path for ``ours`` (None: ``models/<workcell>.pt`` if shipped, else untrained)."""
    scenario: str = "free"
    """Scenario name (see ``scenario_names()``)."""
    seed: int = 0
    """Scenario seed."""
    realtime: bool = False
    """Pace to the wall clock (True) or lock-step (False)."""
    physics_hz: float = 500.0
    """Physics rate [Hz] (>= 500)."""
    camera_backend: RayBackend = "mujoco"
    """Ray caster of the simulated camera."""
    camera_decimation: int | None = None
    """Render every k-th pixel along rows and columns; None: 4 in real-time mode (a 640 x 480 frame
    costs about 0.1 s on a small CPU), 1 (full resolution) in lock-step."""
    record_path: str | None = None
    """Write the trajectory (npz) there when stopped or reset."""
    snapshot_points: int = 20000
    """At most this many cloud points in a snapshot."""
    stop_at_end: bool = False
    """Pause the thread when the trial ends (True) or keep holding the last target (False)."""
    max_ticks: int | None = None
    """Stop the thread after this many ticks (bounded runs)."""


def default_bundle_path(workcell: Workcell) -> str | None:
    """``models/<stem>.pt`` for the ``<stem>.yaml`` beside the workcell (same hash), if that bundle exists."""
    from toolaware_core.workcell import load_workcell, workcell_hash
    from toolaware_core.workcell.summary import REPO_ROOT

    if not workcell.source_dir:
        return None
    want = workcell_hash(workcell)
    for yaml in sorted(Path(workcell.source_dir).glob("*.yaml")):
        p = REPO_ROOT / "models" / f"{yaml.stem}.pt"
        if not p.is_file():
            continue
        try:
            same = workcell_hash(load_workcell(yaml)) == want
        except ToolawareError:
            continue
        if same:
            return str(p)
    return None


class LiveSim:
    """A simulated cell in a background thread.

    Args:
        workcell: the cell (its ``scene_obstacles`` are placed in the scene).
        config: options.
    """

    def __init__(self, workcell: Workcell, config: LiveSimConfig | None = None) -> None:
        self.workcell = workcell
        self.cfg = config or LiveSimConfig()
        self._lock = threading.RLock()
        self._subs: Subscribers[SimSnapshot] = Subscribers()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._scene_obstacles: tuple[SceneObstacle, ...] = workcell.scene_obstacles
        self._tool: ToolBox = workcell.tool.default
        self._scenario, self._seed = self.cfg.scenario, self.cfg.seed
        self._controller: Controller | None = None
        self.error: BaseException | None = None
        """The exception that stopped the thread, if any."""
        self._build()

    # ------------------------------------------------------------------ construction
    def _build(self) -> None:
        import dataclasses

        from toolaware_core.control.registry import make_controller

        wc = dataclasses.replace(self.workcell, scene_obstacles=self._scene_obstacles)
        if self._controller is None:
            opts = dict(self.cfg.controller_options)
            if self.cfg.controller == "ours" and "bundle" not in opts:
                bundle = self.cfg.bundle or default_bundle_path(self.workcell)
                if bundle is not None:
                    opts["bundle"] = bundle
            self._controller = make_controller(self.cfg.controller, wc, **opts)
        dec = self.cfg.camera_decimation
        if dec is None:
            dec = 4 if self.cfg.realtime else 1
        sc = make_scenario(self._scenario, wc, self._seed)
        self.loop = SimLoop(
            wc,
            self._controller,
            sc,
            camera_backend=self.cfg.camera_backend,
            camera_decimation=dec,
            physics_hz=self.cfg.physics_hz,
            record_path=self.cfg.record_path,
            snapshot_points=self.cfg.snapshot_points,
            tool_box=self._tool,
        )
        self._target: np.ndarray | None = None
        self._mode: ModeName | None = None

    # ------------------------------------------------------------------ commands
    def set_target(self, T_base_target: np.ndarray | None) -> None:
        """Override the scenario's target with a (4, 4) flange pose in the base frame (None: back to the scenario)."""
        if T_base_target is not None:
            T = np.asarray(T_base_target, float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ToolawareError(f"set_target: got shape {T.shape}; allowed: a finite (4, 4) pose")
            T_base_target = T
        with self._lock:
            self.loop.target_override = T_base_target

    def set_mode(self, mode: ModeName | None) -> None:
        """Override the interaction mode (``engage`` | ``protective``; None: back to the scenario's)."""
        if mode is not None and mode not in ("engage", "protective"):
            raise ToolawareError(f"set_mode: got {mode!r}; allowed: 'engage', 'protective'")
        with self._lock:
            self.loop.mode_override = mode

    def set_tool(self, tool_box: ToolBox) -> None:
        """Change the tool box on the flange (scene, camera and controller)."""
        with self._lock:
            self._tool = tool_box
            self.loop.set_tool(tool_box)

    def set_scenario(self, name: str, seed: int | None = None) -> None:
        """Switch to another scenario (rebuilds obstacles and schedule; the robot restarts)."""
        make_scenario(name, self.workcell, 0 if seed is None else seed)  # validates the name first
        with self._lock:
            self._finish_recording()
            self._scenario = name
            if seed is not None:
                self._seed = seed
            self._build()

    def set_scene_obstacles(self, obstacles: tuple[SceneObstacle, ...]) -> None:
        """Replace the user-placed obstacles (rebuilds the scene; the robot restarts)."""
        with self._lock:
            self._finish_recording()
            self._scene_obstacles = tuple(obstacles)
            self._build()

    def reset(self, seed: int | None = None) -> None:
        """Restart the scenario (optionally with a new seed)."""
        with self._lock:
            self._finish_recording()
            if seed is not None:
                self._seed = seed
            self._build()

    def _finish_recording(self) -> None:
        if self.loop.recorder is not None and self.loop.recorder.rows:
            self.loop.close()

    # ------------------------------------------------------------------ state
    def snapshot(self) -> SimSnapshot | None:
        """The latest snapshot (None before the first tick)."""
        with self._lock:
            return self.loop.last_snapshot

    def subscribe(self, callback: Callback) -> Callable[[], None]:
        """Call ``callback(snapshot)`` after every tick (on the sim thread; keep it short).
        Returns a function that unsubscribes."""
        return self._subs.add(callback)

    @property
    def running(self) -> bool:
        """The background thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> SimSnapshot:
        """Run n ticks synchronously (only while the thread is not running)."""
        if self.running:
            raise ToolawareError("step: the simulation thread is running; stop() it first")
        snap = None
        for _ in range(n):
            snap = self._tick(None)
        assert snap is not None
        return snap

    def _tick(self, clock0: tuple[float, float] | None) -> SimSnapshot:
        """One tick; ``clock0`` = (wall time, sim time) at start, for the real-time factor."""
        with self._lock:
            loop = self.loop
            if self.cfg.realtime:
                t0 = time.perf_counter()
                cmd, sc = loop.control()
                late = min(time.perf_counter() - t0, loop.dt)
                ms = 0.0
                if late > loop.world.physics_dt:  # physics ran on the old command meanwhile
                    ms += loop.world.step(loop.robot.target, late)
                ms += loop.apply(cmd, loop.dt - late if late > loop.world.physics_dt else None)
                rtf = float("nan")
                if clock0 is not None and time.perf_counter() > clock0[0]:
                    rtf = (loop.world.t - clock0[1]) / (time.perf_counter() - clock0[0])
                snap = loop.finish_tick(cmd, sc, ms, rtf=rtf)
            else:
                snap = loop.step()
        self._subs.publish(snap)
        return snap

    def _run(self) -> None:
        wall0 = time.perf_counter()
        t_sim0 = self.loop.world.t
        ticks = 0
        try:
            while not self._stop.is_set():
                if self.cfg.stop_at_end and self.loop.done:
                    break
                self._tick((wall0, t_sim0))
                ticks += 1
                if self.cfg.max_ticks is not None and ticks >= self.cfg.max_ticks:
                    break
                if self.cfg.realtime:
                    ahead = (self.loop.world.t - t_sim0) - (time.perf_counter() - wall0)
                    if ahead > 0:
                        time.sleep(ahead)
        except BaseException as e:  # noqa: BLE001 - reported through .error, the thread must not die silently
            self.error = e

    def start(self) -> None:
        """Run in a background thread (no-op if already running)."""
        with self._lock:
            if self.running:
                return
            self._stop.clear()
            self.error = None
            self._thread = threading.Thread(target=self._run, name="toolaware-livesim", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 5.0) -> Path | None:
        """Stop the thread, write the recording (if configured); returns its path."""
        self._stop.set()
        th = self._thread
        if th is not None:
            th.join(timeout)
        self._thread = None
        with self._lock:
            return self.loop.close() if self.loop.recorder is not None else None
