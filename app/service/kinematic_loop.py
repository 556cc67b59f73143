"""A model-free live loop: the nominal differential IK driving an ideal position-controlled arm.

It implements the :class:`~app.service.sessions.LiveLoop` protocol (the subset of
``toolaware_core.sim.LiveSim`` the service uses), so sessions, the stream and the benchmark work
on any machine, with or without MuJoCo and a trained model. It has no perception: ``v_body``,
``v_tool`` and ``occupancy`` are None and the branch is always ``"ik"``. The service names it
``kinematic`` in the session info, so a client never mistakes it for the learned controller.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from toolaware_core.control.ik import DiffIKConfig, diff_ik_step
from toolaware_core.robot import load_robot
from toolaware_core.subscribers import Subscribers
from toolaware_core.workcell import ToolBox, Workcell


@dataclass(frozen=True)
class KinematicSnapshot:
    """State after one control tick (field names as ``toolaware_core.sim.SimSnapshot``)."""

    t: float
    """Session time [s]."""
    tick: int
    """Control ticks since start."""
    q: np.ndarray
    """(nq,) joint positions [rad] (ideal tracking: equal to the last q_des)."""
    dq: np.ndarray
    """(nq,) joint speeds [rad/s]."""
    q_des: np.ndarray
    """(nq,) joint target of this tick [rad]."""
    T_world_ee: np.ndarray
    """(4, 4) flange pose in the world."""
    T_base_target: np.ndarray
    """(4, 4) target flange pose in the base frame."""
    mode: str
    """Interaction mode (``engage`` | ``protective``)."""
    tool_box: ToolBox
    """Tool box in use."""
    timings: dict[str, float]
    """Compute time of this tick: ``total_ms``."""
    branch: str = "ik"
    """Always ``ik`` (no learned policy in this loop)."""
    hold: bool = False
    """Never holds (no faults can arise without perception)."""
    fault: str | None = None
    """Always None."""
    v_body: float | None = None
    """None: no safety critic without a model."""
    v_tool: float | None = None
    """None: no safety critic without a model."""
    v: float | None = None
    """None: no safety critic without a model."""
    occupancy: np.ndarray | None = None
    """None: no perception."""
    outcome: str = "running"
    """Always ``running`` (no scenario)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Nothing; kept for symmetry with richer loops."""


class KinematicLoop:
    """Runs :func:`diff_ik_step` at the workcell's control rate in a background thread.

    Args:
        workcell: the cell (robot, limits, control rate, default tool and mode).
        rate_hz: control rate [Hz]; default ``workcell.control.rate_hz``.
    """

    def __init__(self, workcell: Workcell, rate_hz: float | None = None) -> None:
        self.workcell = workcell
        self.robot = load_robot(workcell)
        self.rate_hz = float(rate_hz or workcell.control.rate_hz)
        self.dt = 1.0 / self.rate_hz
        self._cfg = DiffIKConfig(
            ee_speed=workcell.limits.ee_speed, joint_speed_fraction=workcell.limits.joint_speed_fraction
        )
        self._lock = threading.Lock()
        self._q = self.robot.q_home.copy()
        self._T_target = self.robot.fk(self._q)
        self._mode: str = workcell.control.mode
        self._tool = workcell.tool.default
        self._subs: Subscribers[KinematicSnapshot] = Subscribers(isolate=True)
        self._snap: KinematicSnapshot | None = None
        self._tick = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._step_locked(0.0)

    def set_target(self, T_base_target: np.ndarray) -> None:
        """New target flange pose (4, 4), base frame; used from the next tick."""
        with self._lock:
            self._T_target = np.array(T_base_target, dtype=float)

    def set_mode(self, mode: str) -> None:
        """``engage`` or ``protective`` (recorded; the nominal IK ignores it)."""
        with self._lock:
            self._mode = mode

    def set_tool(self, tool: ToolBox) -> None:
        """Tool box in use (recorded; the nominal IK ignores it)."""
        with self._lock:
            self._tool = tool

    def subscribe(self, fn: Callable[[KinematicSnapshot], None]) -> Callable[[], None]:
        """Call ``fn(snapshot)`` on the loop thread after every tick; returns the unsubscribe function."""
        return self._subs.add(fn)

    def snapshot(self) -> KinematicSnapshot | None:
        """Latest state."""
        return self._snap

    def start(self) -> None:
        """Run the loop in a background thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="toolaware-kinematic-loop", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop the thread (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)

    def step(self, n: int = 1) -> None:
        """Run ``n`` ticks synchronously (when not started)."""
        for _ in range(n):
            self._tick_once()

    def _step_locked(self, compute_s: float) -> KinematicSnapshot:
        q_prev = self._q
        t0 = time.perf_counter()
        q_des = diff_ik_step(self.robot, q_prev, self._T_target, self.dt, self._cfg) if self._tick else q_prev
        self._q = q_des
        T_world_ee = self.robot.T_world_base @ self.robot.fk(q_des)
        ms = (time.perf_counter() - t0) * 1e3 + compute_s
        snap = KinematicSnapshot(
            t=self._tick * self.dt,
            tick=self._tick,
            q=q_des.copy(),
            dq=(q_des - q_prev) / self.dt,
            q_des=q_des.copy(),
            T_world_ee=T_world_ee,
            T_base_target=self._T_target.copy(),
            mode=self._mode,
            tool_box=self._tool,
            timings={"total_ms": ms},
        )
        self._snap = snap
        self._tick += 1
        return snap

    def _tick_once(self) -> None:
        with self._lock:
            snap = self._step_locked(0.0)
        self._subs.publish(snap)

    def _run(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            self._tick_once()
            next_t += self.dt
            delay = next_t - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -5 * self.dt:  # more than 5 ticks late (100 ms at 50 Hz): drop them
                next_t = time.perf_counter()
            # up to 5 ticks late: run them back to back, so session time keeps wall-clock pace
