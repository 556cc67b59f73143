"""The real control loop: a RobotDriver, a DepthSource and a controller, paced at the control rate.

Ticks are paced to the rate; a tick that starts more than one period late drops the missed periods
(``skipped_periods``) instead of catching up in a burst, since each target is one period's step.

One tick: read the joints -> take the newest cloud -> the dead-man rule (no cloud, a cloud older than
``cloud_timeout_s``, or no operator heartbeat within ``heartbeat_timeout_s``: hold) -> the controller
(``Controller.compute``) -> send ``q_des`` (or hold when the controller holds). A dry run computes the
same commands and sends nothing. A driver error (lost connection, robot error state, timeout) ends
the loop after a hold is commanded (best effort: with the connection gone the arm keeps its last
target, at most one control step from where it stood).

Holds are commanded once, when they start (``RobotDriver.hold``: target = measured position); the
driver keeps that target until the next command. After a dead-man hold the controller is reset to
the measured joints (its occupancy memory restarts).

The speed scale multiplies the controller's joint and flange speed limits (its ``StepLimiter``), so
the commands themselves are slower; it does not change the workcell (nor its hash).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toolaware_core.control.inputs import ControlInput, Controller, Diagnostics
from toolaware_core.control.limits import StepLimiter
from toolaware_core.drivers.base import DepthSource, JointState, RobotDriver
from toolaware_core.drivers.errors import DriverError
from toolaware_core.errors import ToolawareError
from toolaware_core.robot.chain import load_chain
from toolaware_core.workcell.schema import ToolBox, Workcell

HOLD_REASONS = ("deadman_cloud", "deadman_heartbeat", "controller", "driver")
"""Why a tick held: no fresh cloud, no operator heartbeat, the controller's own fault, a driver error."""


@dataclass(frozen=True)
class RealLoopConfig:
    """Options of :class:`RealLoop`."""

    dry_run: bool = False
    """Compute commands but send nothing to the robot (not even holds)."""
    speed_scale: float = 1.0
    """Multiplies the controller's joint and flange speed limits, in (0, 1]."""
    cloud_timeout_s: float | None = None
    """Dead-man: hold when the newest cloud is older than this [s]; None: the workcell's
    ``control.max_cloud_age_s``."""
    heartbeat_timeout_s: float | None = None
    """Dead-man: hold when the operator's session sent no heartbeat for this long [s]; None: off."""
    rate_hz: float | None = None
    """Loop rate [Hz]; None: the workcell's ``control.rate_hz``."""
    max_ticks: int | None = None
    """Stop after this many ticks (None: until :meth:`RealLoop.stop`)."""
    realtime: bool = True
    """Pace ticks to the rate; False runs them back to back (tests)."""
    warmup_ticks: int = 3
    """Controller ticks run (and thrown away) in :meth:`RealLoop.start` on the first cloud, so the
    first real tick does not pay for lazy initialisation (TorchScript, kernels)."""
    history: int | None = None
    """Tick reports kept in :attr:`RealLoop.ticks` (None: all); a long-running loop (a service
    session) keeps the last N, and :meth:`RealLoop.report` then summarises those."""

    def __post_init__(self) -> None:
        if not 0 < self.speed_scale <= 1:
            raise ToolawareError(f"speed_scale: got {self.speed_scale!r}; allowed: (0, 1]")
        for name in ("cloud_timeout_s", "heartbeat_timeout_s", "rate_hz"):
            v = getattr(self, name)
            if v is not None and not (v > 0 and np.isfinite(v)):
                raise ToolawareError(f"{name}: got {v!r}; allowed: a finite value > 0, or None")
        if self.max_ticks is not None and self.max_ticks < 1:
            raise ToolawareError(f"max_ticks: got {self.max_ticks!r}; allowed: >= 1 or None")
        if self.history is not None and self.history < 1:
            raise ToolawareError(f"history: got {self.history!r}; allowed: >= 1 or None")


@dataclass(frozen=True)
class TickReport:
    """What one tick did."""

    tick: int
    t: float
    """Loop clock at the start of the tick [s]."""
    q: np.ndarray
    """(nq,) measured joints [rad]."""
    q_des: np.ndarray | None
    """(nq,) the controller's target [rad] (None when it did not run)."""
    sent: bool
    """A target (or a hold) went to the robot."""
    hold: bool
    hold_reason: str | None
    """One of :data:`HOLD_REASONS`, or None."""
    message: str
    """Why it held, readable."""
    branch: str
    """Controller branch (``ik`` | ``rl`` | ``hold``), or ``none`` when it did not run."""
    timings: dict[str, float] = field(default_factory=dict)
    """Wall time [ms]: read_ms, cloud_ms, control_ms, send_ms, tick_ms and the controller's stages."""
    diag: Diagnostics | None = None
    """The controller's diagnostics (critic values, occupancy, fault), None when it did not run."""


class HeartbeatFile:
    """An operator heartbeat through a file: the session touches it, its mtime is the beat."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def age_s(self) -> float:
        """Seconds since the file was last touched (inf if it does not exist)."""
        try:
            return max(0.0, time.time() - os.stat(self.path).st_mtime)
        except FileNotFoundError:
            return float("inf")


def scale_speed(controller: Controller, scale: float) -> None:
    """Multiply the controller's speed limits (its ``limiter``: a StepLimiter) by ``scale``."""
    if scale == 1.0:
        return
    lim = getattr(controller, "limiter", None)
    if not isinstance(lim, StepLimiter):
        raise ToolawareError(
            f"speed_scale: controller {getattr(controller, 'name', controller)!r} has no StepLimiter;"
            " allowed: 1.0 for it"
        )
    controller.limiter = dataclasses.replace(  # type: ignore[attr-defined]
        lim, dq_max=lim.dq_max * scale, ee_speed=lim.ee_speed * scale
    )


class RealLoop:
    """Drive a robot from a depth source with a controller, with a dead-man rule.

    Args:
        workcell: the cell (rate, cloud age, robot for the default target).
        robot: the arm (:class:`~toolaware_core.drivers.base.RobotDriver`).
        depth: the camera (:class:`~toolaware_core.drivers.base.DepthSource`).
        controller: a registry controller (``make_controller("ours", workcell, ...)``).
        config: options.
        clock: the loop clock [s], shared with the drivers' stamps.
        sleep: how to wait [s] (tests pass a no-op).
        heartbeat_file: optional operator heartbeat file (see :class:`HeartbeatFile`).
    """

    def __init__(
        self,
        workcell: Workcell,
        robot: RobotDriver,
        depth: DepthSource,
        controller: Controller,
        config: RealLoopConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        heartbeat_file: str | Path | None = None,
    ) -> None:
        self.workcell = workcell
        self.robot, self.depth, self.controller = robot, depth, controller
        self.cfg = config or RealLoopConfig()
        self.clock, self.sleep = clock, sleep
        self.period = 1.0 / (self.cfg.rate_hz or workcell.control.rate_hz)
        self.cloud_timeout = self.cfg.cloud_timeout_s or workcell.control.max_cloud_age_s
        self.heartbeat_file = HeartbeatFile(heartbeat_file) if heartbeat_file is not None else None
        scale_speed(controller, self.cfg.speed_scale)
        self._chain = load_chain(workcell)
        self.T_base_target: np.ndarray | None = None
        """(4, 4) target flange pose, base frame; None until :meth:`start` (then: the start pose)."""
        self.mode: str | None = None
        self.tool_box: ToolBox | None = None
        self.ticks: deque[TickReport] = deque(maxlen=self.cfg.history)
        self.fault: DriverError | None = None
        """The driver error that ended the loop, if any."""
        self._last_beat = -np.inf
        self._holding: str | None = None
        self._stop = False
        self._tick = 0

    # ------------------------------------------------------------------ operator side
    def heartbeat(self) -> None:
        """The operator's session is alive (call more often than ``heartbeat_timeout_s``)."""
        self._last_beat = self.clock()

    def set_target(self, T_base_target: np.ndarray) -> None:
        """New target flange pose (4, 4), base frame."""
        T = np.asarray(T_base_target, float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ToolawareError(f"target: got {T!r}; allowed: a finite (4, 4) pose, base frame")
        self.T_base_target = T

    def set_mode(self, mode: str | None) -> None:
        """``engage`` | ``protective`` (None keeps the controller's)."""
        self.mode = mode

    def set_tool(self, tool_box: ToolBox | None) -> None:
        """The tool box on the flange (None keeps the controller's)."""
        self.tool_box = tool_box

    def stop(self) -> None:
        """End :meth:`run` after the current tick."""
        self._stop = True

    # ------------------------------------------------------------------ loop
    def start(self) -> JointState:
        """Read the arm, reset the controller there; the default target is the flange pose now."""
        state = self.robot.read_state()
        if self.T_base_target is None:
            self.T_base_target = self._chain.link_pose(state.q, self._chain.ee_frame)
        cloud = self.depth.latest()
        if cloud is not None:
            for _ in range(self.cfg.warmup_ticks):
                self.controller.reset(state.q)
                T = self.T_base_target
                self.controller.compute(
                    ControlInput(
                        state.q, state.dq, T, points=cloud.points, stamp=cloud.stamp, now=cloud.stamp
                    )
                )
        self.controller.reset(state.q)
        self._last_beat = self.clock()  # the session that started the loop is alive now
        return state

    def _heartbeat_age(self, now: float) -> float:
        age = now - self._last_beat
        if self.heartbeat_file is not None:
            age = min(age, self.heartbeat_file.age_s())
        return age

    def _hold(self, reason: str) -> bool:
        """Command a hold when one starts; returns whether something was sent."""
        first = self._holding is None
        self._holding = reason
        if self.cfg.dry_run or not first:
            return False
        self.robot.hold()
        return True

    def tick(self) -> TickReport:
        """One control tick (raises :class:`DriverError` after commanding a hold on a driver fault)."""
        t0 = self.clock()
        k, self._tick = self._tick, self._tick + 1
        tm: dict[str, float] = {}
        try:
            state = self.robot.read_state()
        except DriverError as e:
            self._fault(e)
            raise
        t1 = self.clock()
        cloud = self.depth.latest()
        t2 = self.clock()
        tm["read_ms"], tm["cloud_ms"] = (t1 - t0) * 1e3, (t2 - t1) * 1e3
        reason, message = None, ""
        if cloud is None:
            reason, message = "deadman_cloud", "no point cloud yet"
        elif t2 - cloud.stamp > self.cloud_timeout:
            reason, message = (
                "deadman_cloud",
                f"cloud is {t2 - cloud.stamp:.3f} s old (> {self.cloud_timeout} s)",
            )
        elif self.cfg.heartbeat_timeout_s is not None and (
            (age := self._heartbeat_age(t2)) > self.cfg.heartbeat_timeout_s
        ):
            reason, message = (
                "deadman_heartbeat",
                f"no operator heartbeat for {age:.2f} s (> {self.cfg.heartbeat_timeout_s} s)",
            )
        q_des, branch, sent, t3, diag = None, "none", False, t2, None
        try:
            if reason is None:
                if self._holding in ("deadman_cloud", "deadman_heartbeat"):
                    self.controller.reset(state.q)  # resume from where the arm stands
                assert cloud is not None and self.T_base_target is not None
                cmd = self.controller.compute(
                    ControlInput(
                        q=state.q, dq=state.dq, T_base_target=self.T_base_target, points=cloud.points,
                        stamp=cloud.stamp, now=t2, tool_box=self.tool_box, mode=self.mode,  # type: ignore[arg-type]
                    )
                )  # fmt: skip
                t3 = self.clock()
                tm["control_ms"] = (t3 - t2) * 1e3
                tm.update({f"ctrl_{n}": v for n, v in cmd.diag.timings.items()})
                q_des, branch, diag = cmd.q_des, cmd.diag.branch, cmd.diag
                if cmd.hold:
                    reason, message = "controller", f"{cmd.diag.fault}: {cmd.diag.fault_message}"
                    sent = self._hold(reason)
                else:
                    self._holding = None
                    if not self.cfg.dry_run:
                        self.robot.send_target(q_des)
                        sent = True
            else:
                sent = self._hold(reason)
        except DriverError as e:
            self._fault(e)
            raise
        t4 = self.clock()
        tm["send_ms"] = (t4 - t3) * 1e3
        tm["tick_ms"] = (t4 - t0) * 1e3
        rep = TickReport(k, t0, state.q, q_des, sent, reason is not None, reason, message, branch, tm, diag)
        self.ticks.append(rep)
        return rep

    def _fault(self, e: DriverError) -> None:
        """A driver failed: command a hold (best effort) and remember why."""
        self.fault = e
        self._holding = "driver"
        if not self.cfg.dry_run:
            try:
                self.robot.hold()
            except DriverError:
                pass  # the connection is gone: the arm keeps its last target

    def run(self, on_tick: Callable[[TickReport], Any] | None = None) -> dict[str, Any]:
        """:meth:`start`, then ticks at the rate until ``max_ticks``, :meth:`stop` or a driver fault.

        Returns:
            :meth:`report` (a driver fault is in ``fault``, not raised).
        """
        self.start()
        t_start = self.clock()
        self._t_start = t_start
        self.skipped = 0
        n, slot = 0, 0
        while not self._stop and (self.cfg.max_ticks is None or n < self.cfg.max_ticks):
            if self.cfg.realtime:
                late = self.clock() - (t_start + slot * self.period)
                if late < 0:
                    self.sleep(-late)
                elif late > self.period:  # never catch up in a burst (each target is one period's step)
                    missed = math.floor(late / self.period)
                    slot += missed
                    self.skipped += missed
            try:
                rep = self.tick()
            except DriverError:
                break
            n, slot = n + 1, slot + 1
            if on_tick is not None:
                on_tick(rep)
        self._t_end = self.clock()
        return self.report()

    def report(self) -> dict[str, Any]:
        """JSON-ready summary: rate, holds, branches, overruns and timing percentiles [ms]."""
        ticks = self.ticks
        t_end = getattr(self, "_t_end", self.clock())
        duration = t_end - getattr(self, "_t_start", ticks[0].t if ticks else t_end)
        starts = np.array([r.t for r in ticks])
        keys = sorted({k for r in ticks for k in r.timings})
        timings = {k: _pct([r.timings[k] for r in ticks if k in r.timings]) for k in keys}
        if len(starts) > 1:
            timings["period_ms"] = _pct(np.diff(starts) * 1e3)
        return {
            "dry_run": self.cfg.dry_run,
            "speed_scale": self.cfg.speed_scale,
            "target_rate_hz": 1.0 / self.period,
            "ticks": len(ticks),
            "duration_s": duration,
            "rate_hz": (len(ticks) - 1) / (starts[-1] - starts[0])
            if len(ticks) > 1 and starts[-1] > starts[0]
            else None,
            "overruns": int(sum(r.timings.get("tick_ms", 0.0) > self.period * 1e3 for r in ticks)),
            "skipped_periods": getattr(self, "skipped", 0),
            "sent": int(sum(r.sent for r in ticks)),
            "holds": dict(Counter(r.hold_reason for r in ticks if r.hold_reason)),
            "branches": dict(Counter(r.branch for r in ticks)),
            "fault": None if self.fault is None else f"{type(self.fault).__name__}: {self.fault}",
            "timings_ms": timings,
        }


def _pct(x: Any) -> dict[str, float]:
    a = np.asarray(x, float)
    if a.size == 0:
        return {}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}
