"""Real-robot sessions: a :class:`~toolaware_core.drivers.real_loop.RealLoop` behind the session protocol.

:class:`RealBackend` opens a session on a real arm (Indy7 over IndyDCP3) and camera (a RealSense, or
a recorded cloud replayed live): it builds the controller and the depth source, connects the driver
(``stream=False`` in a dry run: nothing is ever sent) and returns a :class:`RealLoopSession`, which
runs ``RealLoop.run`` in its own thread and implements :class:`~app.service.sessions.LiveLoop`.

Safety, in this module's terms:

- Commands (target, mode, tool) are queued and handed to the loop between two ticks, so a frame
  always shows the command its tick used (``applied_seq`` is exact).
- The operator heartbeat of the dead-man rule is :meth:`RealLoopSession.heartbeat`; the service
  calls it on every authenticated request to the session and every message on its stream. With no
  heartbeat for ``heartbeat_timeout_s`` the loop holds (``fault: deadman_heartbeat``) until one comes.
- A driver error, or any exception in the loop, ends the thread after a hold (best effort); the
  session stays listed with ``status: fault`` and the error in ``loop_error`` until it is deleted.
- The thread always closes the driver (``StopMotion`` + ``StopTeleOp`` when streaming) and stops
  the depth source when it ends, whether by a fault or by :meth:`RealLoopSession.stop`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from toolaware_core.drivers.errors import DriverError
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.robot.chain import load_chain
from toolaware_core.subscribers import Subscribers
from toolaware_core.workcell import ToolBox, Workcell

if TYPE_CHECKING:
    from app.service.sessions import SessionRequest
    from toolaware_core.drivers.base import DepthSource
    from toolaware_core.drivers.real_loop import RealLoop, TickReport

HISTORY_TICKS = 3000
"""Tick reports a session's loop keeps (one minute at 50 Hz), so a long session's memory stays bounded."""


@dataclass(frozen=True)
class RealSessionOptions:
    """What a real-robot session runs on (the ``driver: real`` fields of ``POST /sessions``)."""

    robot_ip: str
    """Controller address: ``HOST`` (standard IndyDCP3 ports) or ``HOST:PORT``."""
    robot: Literal["indy"] = "indy"
    """Robot driver (only the Indy7 over IndyDCP3 so far)."""
    robot_index: int = 0
    """IndyDCP3 robot index (0: ports 2000x, 1: 3000x)."""
    rpc_timeout_s: float = 0.1
    """Deadline of every robot call [s]."""
    camera: str = "realsense"
    """``realsense``, ``realsense:SERIAL`` or ``recorded:PATH`` (as the client gave it)."""
    recorded_path: Path | None = None
    """The file of a ``recorded:PATH`` camera, resolved (the route keeps it inside the runs root)."""
    camera_name: str | None = None
    """Workcell camera (None: the first)."""
    controller: str = "ours"
    """Registered controller: ``ours`` (the learned one) or ``ik`` (no avoidance, for commissioning)."""
    dry_run: bool = True
    """Compute and stream commands, send nothing to the robot."""
    speed_scale: float = 0.5
    """Multiplies the controller's joint and flange speed limits, in (0, 1]."""
    heartbeat_timeout_s: float = 1.0
    """Dead-man: hold when the client sent nothing for this long [s]."""
    cloud_timeout_s: float | None = None
    """Dead-man: hold on a cloud older than this [s] (None: the workcell's ``control.max_cloud_age_s``)."""

    def summary(self) -> dict[str, Any]:
        """JSON-ready fields for the session info (the camera as given: no server paths)."""
        return {
            "robot": self.robot,
            "robot_ip": self.robot_ip,
            "robot_index": self.robot_index,
            "rpc_timeout_ms": self.rpc_timeout_s * 1e3,
            "camera": self.camera,
            "camera_name": self.camera_name,
            "controller": self.controller,
            "dry_run": self.dry_run,
            "speed_scale": self.speed_scale,
            "heartbeat_timeout_s": self.heartbeat_timeout_s,
            "cloud_timeout_s": self.cloud_timeout_s,
        }


@dataclass(frozen=True)
class RealSnapshot:
    """One tick of a real session (field names as ``toolaware_core.sim.SimSnapshot`` where they exist)."""

    t: float
    """Session time [s] since the first tick."""
    tick: int
    q: np.ndarray
    """(nq,) measured joints [rad]."""
    q_des: np.ndarray
    """(nq,) the controller's target [rad] (the measured joints when it did not run)."""
    T_world_ee: np.ndarray
    """(4, 4) flange pose of the measured joints, world frame."""
    T_base_target: np.ndarray
    """(4, 4) target flange pose used by this tick, base frame."""
    mode: str
    tool_box: ToolBox
    timings: dict[str, float]
    """[ms]: ``total_ms`` (controller), ``read_ms``, ``cloud_ms``, ``control_ms``, ``send_ms``, ``tick_ms``, stages."""
    branch: str
    """``ik`` | ``rl`` | ``hold`` (``hold`` also when a dead-man hold kept the controller from running)."""
    hold: bool
    fault: str | None
    """``deadman_cloud`` | ``deadman_heartbeat`` | a controller fault code | ``driver`` | ``error``."""
    hold_reason: str | None
    """``deadman_cloud`` | ``deadman_heartbeat`` | ``controller`` | ``driver`` (None: no hold)."""
    message: str
    """Why it held, readable."""
    sent: bool
    """A target (or a hold) went to the robot on this tick (never in a dry run)."""
    v_body: float | None = None
    v_tool: float | None = None
    v: float | None = None
    occupancy: np.ndarray | None = None
    outcome: str = "running"


class RealLoopSession:
    """Runs a :class:`RealLoop` in a thread ``toolaware-real-loop`` (the :class:`LiveLoop` protocol).

    Args:
        workcell: the cell.
        loop: the loop (its driver already connected).
        robot: the loop's driver (closed when the thread ends).
        depth: the loop's depth source (stopped when the thread ends, if it can be).
        options: what the session was opened with.
    """

    def __init__(
        self, workcell: Workcell, loop: RealLoop, robot: Any, depth: DepthSource, options: RealSessionOptions
    ) -> None:
        self.workcell, self.loop, self.robot, self.depth, self.options = workcell, loop, robot, depth, options
        b = workcell.robot.base
        self._T_world_base = make_transform(b.xyz, b.rpy)
        self._chain = load_chain(workcell)
        self._lock = threading.Lock()
        self._pending: dict[str, Callable[[], None]] = {}
        self._subs: Subscribers[RealSnapshot] = Subscribers(isolate=True)  # never stops the robot's loop
        self._snap: RealSnapshot | None = None
        self._t0: float | None = None
        self._thread: threading.Thread | None = None
        self._last_beat = time.monotonic()
        self.error: BaseException | None = None
        """What ended the loop (a driver error, or any other exception), None while it runs."""
        self.closed = False
        """The driver was closed and the depth source stopped (the thread has ended)."""

    # ------------------------------------------------------------------ operator side
    def heartbeat(self) -> None:
        """The operator's client is alive (resets the dead-man timer)."""
        self._last_beat = time.monotonic()
        self.loop.heartbeat()

    def heartbeat_age_s(self) -> float:
        """Seconds since the last heartbeat."""
        return time.monotonic() - self._last_beat

    def set_target(self, T_base_target: np.ndarray) -> None:
        """New target flange pose (4, 4), base frame; used from the next tick."""
        T = np.array(T_base_target, dtype=float)
        self._queue("target", lambda: self.loop.set_target(T))

    def set_mode(self, mode: Any) -> None:
        """``engage`` | ``protective``; used from the next tick."""
        self._queue("mode", lambda: self.loop.set_mode(mode))

    def set_tool(self, tool: ToolBox) -> None:
        """Tool box on the flange; used from the next tick."""
        self._queue("tool", lambda: self.loop.set_tool(tool))

    def _queue(self, key: str, apply: Callable[[], None]) -> None:
        with self._lock:
            self._pending[key] = apply

    # ------------------------------------------------------------------ LiveLoop
    def subscribe(self, fn: Callable[[RealSnapshot], None]) -> Callable[[], None]:
        """Call ``fn(snapshot)`` on the loop thread after every tick; returns the unsubscribe function."""
        return self._subs.add(fn)

    def snapshot(self) -> RealSnapshot | None:
        """Latest tick, or None before the first."""
        return self._snap

    def start(self) -> None:
        """Run the loop in a background thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="toolaware-real-loop", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float | None = None) -> None:
        """End the loop after its current tick, wait for the thread (driver closed), idempotent."""
        self.loop.stop()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=timeout_s if timeout_s is not None else 5.0 + 4 * self.options.rpc_timeout_s)

    @property
    def running(self) -> bool:
        """The loop thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ loop thread
    def _run(self) -> None:
        err: BaseException | None = None
        try:
            self.loop.run(self._on_tick)
            err = self.loop.fault
        except Exception as e:  # start() failed, or the controller raised: hold, then report
            err = e
            if not self.options.dry_run:
                try:
                    self.robot.hold()
                except DriverError:
                    pass
        finally:
            try:
                self._close()
            finally:
                if err is not None:  # the hold frame first, then the error: a status that reads
                    self._publish_fault(err)  # "fault" always comes with the fault frame
                self.error = err

    def _close(self) -> None:
        try:
            self.robot.close()
        finally:
            stop = getattr(self.depth, "stop", None)
            try:
                if stop is not None:
                    stop()
            finally:
                self.closed = True

    def _on_tick(self, rep: TickReport) -> None:
        snap = self._snapshot_of(rep)
        with self._lock:
            self._snap = snap
            pending, self._pending = list(self._pending.values()), {}
        for apply in pending:  # between two ticks: the next tick uses them, and its frame shows them
            apply()
        self._subs.publish(snap)

    def _snapshot_of(self, rep: TickReport) -> RealSnapshot:
        loop, d = self.loop, rep.diag
        if self._t0 is None:
            self._t0 = rep.t
        q = np.asarray(rep.q, float)
        T_world_ee = self._T_world_base @ self._chain.link_pose(q, self._chain.ee_frame)
        timings = dict(rep.timings)
        total = timings.get("ctrl_total_ms", timings.get("control_ms"))
        if total is not None:
            timings["total_ms"] = total
        fault: str | None = None
        if rep.hold_reason == "controller":
            fault = None if d is None else d.fault
        elif rep.hold_reason is not None:
            fault = rep.hold_reason
        T_t = loop.T_base_target if loop.T_base_target is not None else np.eye(4)
        return RealSnapshot(
            t=rep.t - self._t0,
            tick=rep.tick,
            q=q,
            q_des=q if rep.q_des is None else np.asarray(rep.q_des, float),
            T_world_ee=T_world_ee,
            T_base_target=np.array(T_t, dtype=float),
            mode=loop.mode or (d.mode if d is not None else self.workcell.control.mode),
            tool_box=loop.tool_box or self.workcell.tool.default,
            timings=timings,
            branch="hold" if rep.hold else rep.branch,
            hold=rep.hold,
            fault=fault,
            hold_reason=rep.hold_reason,
            message=rep.message,
            sent=rep.sent,
            v_body=None if d is None else d.v_body,
            v_tool=None if d is None else d.v_tool,
            v=None if d is None else d.v,
            occupancy=None if d is None else d.occupancy,
        )

    def _publish_fault(self, err: BaseException) -> None:
        """One last frame saying the loop stopped on ``err`` and the arm was told to hold."""
        last = self._snap
        if last is None:
            return
        import dataclasses

        snap = dataclasses.replace(
            last,
            tick=last.tick + 1,
            branch="hold",
            hold=True,
            fault="driver" if isinstance(err, DriverError) else "error",
            hold_reason="driver",
            message=f"{type(err).__name__}: {err}",
            sent=False,
            timings={},
        )
        with self._lock:
            self._snap = snap
        self._subs.publish(snap)


def _depth_source(workcell: Workcell, options: RealSessionOptions) -> DepthSource:
    from toolaware_core.drivers.errors import CameraError
    from toolaware_core.drivers.realsense import find_camera

    kind, _, arg = options.camera.partition(":")
    cam = find_camera(workcell, options.camera_name)
    if kind == "recorded":
        from toolaware_core.drivers.recorded import RecordedCloudSource

        return RecordedCloudSource(options.recorded_path or arg, rate_hz=cam.rate_hz)
    if kind == "realsense":
        from toolaware_core.drivers.realsense import open_realsense

        return open_realsense(workcell, cam.name, serial=arg or None)
    raise CameraError(f"camera: got {options.camera!r}; allowed: realsense, realsense:SERIAL, recorded:PATH")


@dataclass
class RealBackend:
    """Opens real-robot sessions (``driver: real``): Indy7 over IndyDCP3 and a RealSense or recorded cloud."""

    name: str = "real"
    """Backend name shown in session info."""
    history: int = HISTORY_TICKS
    """Tick reports each loop keeps."""

    def open(self, workcell: Workcell, request: SessionRequest) -> RealLoopSession:
        """Build the controller and camera, connect the arm, return the (not yet started) session.

        Raises:
            ToolawareError: a bad bundle or camera (``CameraError``), a speed scale the controller
                cannot apply; ``DriverError`` subclasses when the robot cannot be reached or is in an
                error state (nothing is left open then).
        """
        from toolaware_core.control.registry import make_controller
        from toolaware_core.drivers.indy import IndyConfig, IndyDriver
        from toolaware_core.drivers.real_loop import RealLoop, RealLoopConfig

        opts = request.real
        assert opts is not None, "RealBackend.open needs SessionRequest.real"
        kw: dict[str, Any] = {}
        if opts.controller == "ours":
            bundle = self.model_label(workcell, request)
            if not bundle.startswith("untrained"):
                kw["bundle"] = bundle
        ctrl = make_controller(opts.controller, workcell, **kw)
        cfg = RealLoopConfig(
            dry_run=opts.dry_run,
            speed_scale=opts.speed_scale,
            cloud_timeout_s=opts.cloud_timeout_s,
            heartbeat_timeout_s=opts.heartbeat_timeout_s,
            history=self.history,
        )
        depth = _depth_source(workcell, opts)
        robot = None
        try:
            robot = IndyDriver(
                IndyConfig(opts.robot_ip, index=opts.robot_index, timeout_s=opts.rpc_timeout_s)
            )
            loop = RealLoop(workcell, robot, depth, ctrl, cfg)
            robot.connect(stream=not opts.dry_run)
        except BaseException:
            if robot is not None:
                robot.close()
            stop = getattr(depth, "stop", None)
            if stop is not None:
                stop()
            raise
        return RealLoopSession(workcell, loop, robot, depth, opts)

    def model_label(self, workcell: Workcell, request: SessionRequest) -> str:
        """The bundle given, else the shipped ``models/<workcell>.pt``, else ``untrained``; ``none`` for ``ik``."""
        opts = request.real
        if opts is not None and opts.controller != "ours":
            return f"none ({opts.controller} controller)"
        if request.model_path is not None:
            return str(request.model_path)
        try:
            from toolaware_core.sim.live import default_bundle_path
        except Exception:
            return "untrained (no bundle found)"
        return default_bundle_path(workcell) or "untrained (no bundle for this workcell yet)"


def robot_key(options: RealSessionOptions) -> str:
    """The robot a session drives (two sessions never drive the same one)."""
    return f"{options.robot}@{options.robot_ip}#{options.robot_index}"


__all__ = ["RealBackend", "RealLoopSession", "RealSessionOptions", "RealSnapshot", "robot_key"]
