"""The real loop as a source of the Live panel: :class:`RealSource` drives a real arm through the
service's :class:`~app.service.real_session.RealLoopSession` and gives the panel what it renders.

The loop thread, the queued commands, the dead-man rule and the fault handling are the session's
(``app/service/real_session.py``, docs/hardware.md); this module only

- opens a session when the panel starts the loop (connecting the driver: ``stream=False`` in a dry
  run) and stops it, which closes the driver, when the panel stops it (a stopped session cannot run
  again: the next Start connects anew);
- converts every :class:`~app.service.real_session.RealSnapshot` into a :class:`RealFrame`, the
  fields the panel reads from ``toolaware_core.sim.LiveSim.snapshot()`` (no ground-truth obstacles:
  a real cell has no known obstacle list; the cloud is the depth source's newest);
- passes the operator heartbeat on (:meth:`RealSource.heartbeat`; the panel calls it while a browser
  is connected, see ``LivePanel._keepalive``).

Scenarios and scene obstacles are simulated only: :meth:`RealSource.set_scenario` is refused and
:meth:`RealSource.set_scene_obstacles` ignored.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from toolaware_core.errors import ToolawareError
from toolaware_core.subscribers import Subscribers
from toolaware_core.workcell import Workcell

if TYPE_CHECKING:
    from app.service.real_session import RealLoopSession, RealSessionOptions, RealSnapshot

OpenSession = Callable[[Workcell, "RealSessionOptions", "Path | None"], "RealLoopSession"]
"""``open(workcell, options, bundle) -> RealLoopSession`` (connected, not started)."""

_EMPTY_CLOUD = np.zeros((0, 3), np.float32)


@dataclass(frozen=True)
class RealFrame:
    """One tick of the real loop as the Live panel renders it (field names as ``SimSnapshot``)."""

    t: float
    """Session time [s] since its first tick."""
    tick: int
    q: np.ndarray
    """(nq,) measured joints [rad]."""
    q_des: np.ndarray
    """(nq,) the controller's target [rad] (the measured joints when it did not run)."""
    T_world_ee: np.ndarray
    """(4, 4) flange pose of the measured joints, world frame."""
    T_base_target: np.ndarray
    """(4, 4) target flange pose used by this tick, base frame."""
    v_body: float
    """Body critic value (NaN when the controller has none or did not run)."""
    v_tool: float
    """Tool critic value (NaN likewise)."""
    branch: str
    """``ik`` | ``rl`` | ``hold``."""
    hold: bool
    fault: str | None
    """``deadman_cloud`` | ``deadman_heartbeat`` | a controller fault | ``driver`` | ``error`` | None."""
    message: str
    """Why it held, readable (empty when it did not)."""
    sent: bool
    """A target (or a hold) went to the robot on this tick (never in a dry run)."""
    mode: str
    timings: dict[str, float]
    """[ms], ``total_ms`` the controller's (the session's timings)."""
    points: np.ndarray
    """(M, 3) float32 newest cloud of the depth source, world frame [m] (not copied)."""
    occupancy: np.ndarray | None
    """(nx, ny, nz) predicted occupancy, None when the controller gives none."""
    scenario: str
    """What runs: ``real robot`` or ``real robot (dry run)``."""
    phase: str
    """``streaming`` | ``dry run`` | ``holding`` | ``fault``."""
    outcome: str
    """``running`` or ``fault``."""
    obstacles: tuple[Any, ...] = ()
    """Always empty: a real cell has no known obstacle list."""
    min_distance: float = float("nan")
    """Unknown on a real cell (no ground truth)."""
    hold_reason: str | None = None
    """``deadman_cloud`` | ``deadman_heartbeat`` | ``controller`` | ``driver`` | None."""


def frame_of(snap: RealSnapshot, points: np.ndarray | None, *, dry_run: bool) -> RealFrame:
    """The panel's view of one real tick; ``points`` (M, 3) is the depth source's newest cloud."""

    def f(v: float | None) -> float:
        return float("nan") if v is None else float(v)

    fault = snap.fault
    if fault is not None and snap.message:
        fault = f"{fault}: {snap.message}"
    faulted = snap.hold_reason == "driver"
    phase = "fault" if faulted else "holding" if snap.hold else "dry run" if dry_run else "streaming"
    return RealFrame(
        t=snap.t,
        tick=snap.tick,
        q=snap.q,
        q_des=snap.q_des,
        T_world_ee=snap.T_world_ee,
        T_base_target=snap.T_base_target,
        v_body=f(snap.v_body),
        v_tool=f(snap.v_tool),
        branch=snap.branch,
        hold=snap.hold,
        fault=fault,
        message=snap.message,
        sent=snap.sent,
        mode=snap.mode,
        timings=snap.timings,
        points=_EMPTY_CLOUD if points is None else points,
        occupancy=snap.occupancy,
        scenario="real robot (dry run)" if dry_run else "real robot",
        phase=phase,
        outcome="fault" if faulted else "running",
        hold_reason=snap.hold_reason,
    )


def open_real_session(
    workcell: Workcell, options: RealSessionOptions, bundle: Path | None
) -> RealLoopSession:
    """Build the controller and the camera and connect the arm (the service's :class:`RealBackend`)."""
    from app.service.real_session import RealBackend
    from app.service.sessions import SessionRequest

    request = SessionRequest(workcell_name=workcell.name, model_path=bundle, real=options)
    return RealBackend().open(workcell, request)


class RealSource:
    """``LiveSimLike`` over a :class:`RealLoopSession` (see the module docstring).

    Args:
        workcell: the cell.
        options: robot, camera, dry run, speed scale, heartbeat timeout.
        bundle: model bundle for the ``ours`` controller (None: the shipped one).
        open_session: how a session is opened (tests may pass their own).
    """

    def __init__(
        self,
        workcell: Workcell,
        options: RealSessionOptions,
        *,
        bundle: Path | None = None,
        open_session: OpenSession | None = None,
    ) -> None:
        self.workcell, self.options, self.bundle = workcell, options, bundle
        self._open = open_session or open_real_session
        self._lock = threading.Lock()
        self._subs: Subscribers[RealFrame] = Subscribers()
        self.session: RealLoopSession | None = None
        """The running (or faulted) session; None while stopped."""
        self._unsub: Callable[[], None] | None = None
        self._latest: RealFrame | None = None
        self._mode: str | None = None
        self._tool: Any = None

    # -- LiveSimLike ---------------------------------------------------------------------------
    def subscribe(self, fn: Callable[[Any], None]) -> Callable[[], None]:
        """Call ``fn(frame)`` on the loop thread after every tick; returns the unsubscribe function."""
        return self._subs.add(fn)

    def start(self) -> None:
        """Connect the arm (a new session) and run the loop; nothing happens while one runs.

        Raises:
            DriverError: the robot cannot be reached or is in an error state (nothing left open).
        """
        with self._lock:
            s = self.session
        if s is not None and s.running:
            return
        self.stop()  # a faulted session (its thread ended, the driver closed) is replaced
        s = self._open(self.workcell, self.options, self.bundle)
        if self._mode is not None:
            s.set_mode(self._mode)
        if self._tool is not None:
            s.set_tool(self._tool)
        unsub = s.subscribe(self._on_snapshot)
        with self._lock:
            self.session, self._unsub = s, unsub
        s.start()

    def stop(self) -> None:
        """Stop the loop and wait for its thread: the driver is closed (StopMotion + StopTeleOp when
        streaming) and the camera stopped. Idempotent."""
        with self._lock:
            s, unsub = self.session, self._unsub
            self.session, self._unsub = None, None
        if s is not None:
            s.stop()
        if unsub is not None:
            unsub()

    def reset(self, seed: int | None = None) -> None:
        """Stop the loop (the next start connects again, its target the flange pose then)."""
        self.stop()

    def snapshot(self) -> RealFrame | None:
        """The latest frame, or None before the first tick."""
        return self._latest

    def set_target(self, T_base_target: np.ndarray) -> None:
        """New target flange pose (4, 4), base frame, for the running loop's next tick (a target is
        not kept across a stop: a new session starts at the flange pose)."""
        s = self.session
        if s is not None:
            s.set_target(T_base_target)

    def set_mode(self, mode: str) -> None:
        """``engage`` | ``protective`` from the next tick (kept for the next session)."""
        self._mode = mode
        s = self.session
        if s is not None:
            s.set_mode(mode)

    def set_tool(self, tool: Any) -> None:
        """Tool box on the flange from the next tick (kept for the next session)."""
        self._tool = tool
        s = self.session
        if s is not None:
            s.set_tool(tool)

    def set_scenario(self, name: str, seed: int = 0) -> None:
        """Refused: scenarios are simulated; a real cell has none."""
        raise ToolawareError(
            f"scenario: got {name!r}; allowed: none with a real robot (scenarios are simulated)"
        )

    def set_scene_obstacles(self, obstacles: Any) -> None:
        """Ignored: scene obstacles are simulated; the real cell's are what the camera sees."""

    # -- operator side and status ---------------------------------------------------------------
    def heartbeat(self) -> None:
        """The operator's browser is connected: resets the dead-man timer of the running loop."""
        s = self.session
        if s is not None:
            s.heartbeat()

    @property
    def running(self) -> bool:
        """The loop thread is alive."""
        s = self.session
        return s is not None and s.running

    @property
    def error(self) -> BaseException | None:
        """What ended the loop (driver error or exception); None while it runs or after a stop."""
        s = self.session
        return None if s is None else s.error

    @property
    def driver_closed(self) -> bool:
        """The current session's driver was closed (True when there is none)."""
        s = self.session
        return s is None or s.closed

    def describe(self) -> str:
        """One line: which robot, dry run or not, the speed scale."""
        return describe_options(self.options)

    # -- loop thread ----------------------------------------------------------------------------
    def _on_snapshot(self, snap: RealSnapshot) -> None:
        s = self.session
        cloud = None
        if s is not None:
            pc = s.depth.latest()
            cloud = None if pc is None else np.asarray(pc.points)
        frame = frame_of(snap, cloud, dry_run=self.options.dry_run)
        self._latest = frame
        self._subs.publish(frame)


def describe_options(o: RealSessionOptions) -> str:
    """``REAL Indy7 at HOST · DRY RUN ...`` for the Live tab and the status line (markdown)."""
    run = (
        "**DRY RUN** (commands computed and shown, nothing sent)"
        if o.dry_run
        else "**STREAMING: the arm moves**"
    )
    return (
        f"**REAL ROBOT** — {o.robot} at `{o.robot_ip}` · {run} · speed scale {o.speed_scale:g} · "
        f"camera `{o.camera}` · controller `{o.controller}`"
    )


def real_sim_factory(options: RealSessionOptions, open_session: OpenSession | None = None) -> Any:
    """A ``SimFactory`` for the Live panel making :class:`RealSource` (the scenario is ignored)."""

    def factory(wc: Workcell, scenario: str, bundle: Path | None) -> RealSource:
        return RealSource(wc, options, bundle=bundle, open_session=open_session)

    return factory


__all__ = ["RealFrame", "RealSource", "describe_options", "frame_of", "open_real_session", "real_sim_factory"]
