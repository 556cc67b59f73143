"""Live sessions: a control loop per session, commands in, a stream of frames out.

A session wraps a :class:`LiveLoop` (the part of ``toolaware_core.sim.LiveSim`` the service uses;
see docs/runtime.md). Loops come from a :class:`SessionBackend`; the service picks ``mujoco``
(the runtime's ``LiveSim`` with the learned controller) when it can be imported, else
``kinematic`` (:mod:`app.service.kinematic_loop`, no learned model). Sessions with
``SessionRequest.real`` set run a real arm (:mod:`app.service.real_session`), only when the
manager was made with ``allow_real=True``, and at most one session per robot.

Commands get increasing sequence numbers. After every tick the session compares the loop's
snapshot with the pending commands; ``applied_seq`` in a frame is the newest command whose effect
is visible in that frame, which is what the benchmark's command latency measures.
"""

from __future__ import annotations

import asyncio
import builtins
import json
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from app.service.real_session import RealBackend, RealSessionOptions, robot_key
from toolaware_core.geometry.transforms import invert_transform, make_transform, matrix_to_rpy
from toolaware_core.workcell import ToolBox, Workcell


class RealRobotRefused(PermissionError):
    """Real-robot sessions are off on this server (the message names the flag that turns them on)."""


class RobotInUse(RuntimeError):
    """Another session already drives this robot."""


class LiveLoop(Protocol):
    """The live control loop of one session (a subset of ``toolaware_core.sim.LiveSim``)."""

    def start(self) -> Any: ...
    def stop(self) -> Any: ...
    def set_target(self, T_base_target: Any) -> None: ...
    def set_mode(self, mode: Any) -> None: ...
    def set_tool(self, tool: ToolBox) -> None: ...
    def subscribe(self, fn: Callable[[Any], None]) -> Callable[[], None]: ...
    def snapshot(self) -> Any: ...


@dataclass(frozen=True)
class SessionRequest:
    """What a client asked for when starting a session."""

    workcell_name: str
    """Name of the workcell (file stem)."""
    model_path: Path | None = None
    """Model bundle to run (inside the runs or models root), or None for the backend's default."""
    scenario: str = "free"
    """Scenario of the simulated cell (obstacles, schedule); ``free`` has none."""
    seed: int = 0
    """Seed of the scenario."""
    real: RealSessionOptions | None = None
    """A real arm and camera to drive (``driver: real``); None: a simulated cell."""


class SessionBackend(Protocol):
    """Makes live loops."""

    name: str
    """Backend name shown in session info (``mujoco``, ``kinematic``)."""

    def open(self, workcell: Workcell, request: SessionRequest) -> LiveLoop: ...

    def model_label(self, workcell: Workcell, request: SessionRequest) -> str:
        """What the loop runs: a bundle path, ``untrained`` or ``none (...)``."""
        ...


class KinematicBackend:
    """Nominal differential IK on an ideal arm (no model, no physics)."""

    name = "kinematic"

    def open(self, workcell: Workcell, request: SessionRequest) -> LiveLoop:
        """A :class:`~app.service.kinematic_loop.KinematicLoop` for the cell."""
        from app.service.kinematic_loop import KinematicLoop

        return KinematicLoop(workcell)

    def model_label(self, workcell: Workcell, request: SessionRequest) -> str:
        """No learned model in this loop."""
        return "none (nominal differential IK)"


class MujocoBackend:
    """The runtime's MuJoCo ``LiveSim`` with the tool-aware controller (docs/runtime.md)."""

    name = "mujoco"

    def open(self, workcell: Workcell, request: SessionRequest) -> LiveLoop:
        """A real-time ``LiveSim`` running ``request.scenario`` with the learned controller."""
        import dataclasses

        from toolaware_core.sim import LiveSim, LiveSimConfig  # type: ignore[attr-defined,unused-ignore]

        names = {f.name for f in dataclasses.fields(LiveSimConfig)}
        kw: dict[str, Any] = {"controller": "ours", "scenario": request.scenario, "seed": request.seed}
        if "realtime" in names:
            kw["realtime"] = True
        if request.model_path is not None:
            for key in ("bundle", "bundle_path", "model", "model_path"):
                if key in names:
                    kw[key] = str(request.model_path)
                    break
        kw = {k: v for k, v in kw.items() if k in names}
        return LiveSim(workcell, LiveSimConfig(**kw))

    def model_label(self, workcell: Workcell, request: SessionRequest) -> str:
        """The bundle given, else the shipped ``models/<workcell>.pt`` LiveSim picks, else ``untrained``."""
        if request.model_path is not None:
            return str(request.model_path)
        from toolaware_core.sim.live import default_bundle_path

        return default_bundle_path(workcell) or "untrained (no bundle for this workcell yet)"


def default_backend() -> SessionBackend:
    """``mujoco`` when ``toolaware_core.sim.LiveSim`` is importable, else ``kinematic``."""
    try:
        from toolaware_core.sim import LiveSim  # type: ignore[attr-defined,unused-ignore]  # noqa: F401
    except Exception:
        return KinematicBackend()
    return MujocoBackend()


def _f(v: Any) -> float | None:
    if v is None:
        return None
    f = float(v)
    return f if np.isfinite(f) else None


def _vec(a: Any) -> list[float]:
    return [round(float(x), 6) for x in np.asarray(a, dtype=float).ravel()]


@dataclass
class _Subscriber:
    loop: asyncio.AbstractEventLoop
    queue: asyncio.Queue[str]
    every: int
    occupancy: bool
    count: int = 0


@dataclass
class Session:
    """One live session: its loop, command bookkeeping and stream subscribers."""

    id: str
    request: SessionRequest
    workcell: Workcell
    backend: str
    loop: LiveLoop
    joint_names: list[str] = field(default_factory=list)
    model: str | None = None
    created_at: float = field(default_factory=time.time)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _seq: int = 0
    _applied: int = 0
    _pending: list[tuple[int, Callable[[Any], bool]]] = field(default_factory=list)
    _subs: list[_Subscriber] = field(default_factory=list)
    _last: dict[str, Any] | None = None
    _ticks: int = 0
    _intervals: deque[float] = field(default_factory=lambda: deque(maxlen=500))
    _t_last: float | None = None
    _unsub: Callable[[], None] | None = None
    _T_base_world: np.ndarray = field(default_factory=lambda: np.eye(4))

    def attach(self) -> None:
        """Subscribe to the loop and start it."""
        b = self.workcell.robot.base
        self._T_base_world = invert_transform(make_transform(b.xyz, b.rpy))
        self._unsub = self.loop.subscribe(self._on_tick)
        self.loop.start()

    def close(self) -> None:
        """Stop the loop and end every stream."""
        if self._unsub is not None:
            self._unsub()
        self.loop.stop()
        with self._lock:
            subs, self._subs = list(self._subs), []
        for s in subs:
            s.loop.call_soon_threadsafe(_put_latest, s.queue, "")

    # ---------------------------------------------------------------- commands
    def _command(self, check: Callable[[Any], bool], apply: Callable[[], None]) -> int:
        with self._lock:
            self._seq += 1
            seq = self._seq
            self._pending.append((seq, check))
        apply()
        return seq

    def set_target(self, xyz: list[float], rpy: list[float]) -> int:
        """New target flange pose in the base frame; returns the command's sequence number."""
        T = make_transform(xyz, rpy)
        return self._command(
            lambda s: np.allclose(np.asarray(s.T_base_target), T, atol=1e-9), lambda: self.loop.set_target(T)
        )

    def set_mode(self, mode: str) -> int:
        """``engage`` or ``protective``; returns the command's sequence number."""
        return self._command(lambda s: s.mode == mode, lambda: self.loop.set_mode(mode))

    def set_tool(self, size: list[float], offset: list[float]) -> int:
        """New tool box (flange frame); returns the command's sequence number."""
        tool = ToolBox(size=tuple(size), offset=tuple(offset))  # type: ignore[arg-type]
        return self._command(lambda s: s.tool_box == tool, lambda: self.loop.set_tool(tool))

    # ---------------------------------------------------------------- frames
    def _frame(self, snap: Any) -> dict[str, Any]:
        T_base_ee = self._T_base_world @ np.asarray(snap.T_world_ee)
        T_t = np.asarray(snap.T_base_target)
        timings = {k: round(float(v), 4) for k, v in dict(getattr(snap, "timings", {}) or {}).items()}
        tool = snap.tool_box
        return {
            "t": round(float(snap.t), 6),
            "tick": int(snap.tick),
            "stamp": time.time(),
            "applied_seq": self._applied,
            "q": _vec(snap.q),
            "q_des": _vec(snap.q_des),
            "ee_xyz": _vec(T_base_ee[:3, 3]),
            "ee_rpy": _vec(matrix_to_rpy(T_base_ee[:3, :3])),
            "target_xyz": _vec(T_t[:3, 3]),
            "target_rpy": _vec(matrix_to_rpy(T_t[:3, :3])),
            "mode": snap.mode,
            "tool": {"size": list(tool.size), "offset": list(tool.offset)},
            "v_body": _f(getattr(snap, "v_body", None)),
            "v_tool": _f(getattr(snap, "v_tool", None)),
            "v": _f(getattr(snap, "v", None)),
            "branch": str(getattr(snap, "branch", "ik")),
            "hold": bool(getattr(snap, "hold", False)),
            "fault": getattr(snap, "fault", None),
            "latency_ms": timings.get("total_ms"),
            "timings": timings,
            "clearance": _f(getattr(snap, "clearance", getattr(snap, "min_distance", None))),
            "collision": bool(getattr(snap, "collision", False)),
            "tool_contact": bool(getattr(snap, "tool_contact", False)),
            "scenario": getattr(snap, "scenario", None),
            "phase": getattr(snap, "phase", None),
            "outcome": str(getattr(snap, "outcome", "running")),
            "hold_reason": getattr(snap, "hold_reason", None),
            "message": getattr(snap, "message", None),
            "sent": getattr(snap, "sent", None),
        }

    def _on_tick(self, snap: Any) -> None:
        now = time.perf_counter()
        with self._lock:
            if self._pending:
                hit = [seq for seq, check in self._pending if check(snap)]
                if hit:
                    top = max(hit)
                    self._applied = max(self._applied, top)
                    self._pending = [(s, c) for s, c in self._pending if s > top]
            if self._t_last is not None:
                self._intervals.append(now - self._t_last)
            self._t_last = now
            self._ticks += 1
            frame = self._frame(snap)
            self._last = frame
            subs = list(self._subs)
        if not subs:
            return
        texts: dict[bool, str] = {}
        for s in subs:
            s.count += 1
            if (s.count - 1) % s.every:
                continue
            if s.occupancy not in texts:
                f = frame
                if s.occupancy:
                    occ = getattr(snap, "occupancy", None)
                    f = dict(frame, occupancy=_sparse_occupancy(occ))
                texts[s.occupancy] = json.dumps(f)
            s.loop.call_soon_threadsafe(_put_latest, s.queue, texts[s.occupancy])

    def subscribe(self, every: int = 1, occupancy: bool = False, maxsize: int = 64) -> asyncio.Queue[str]:
        """An asyncio queue (of the running event loop) receiving every ``every``-th frame as JSON.

        An empty string means the session ended. When a client reads too slowly the oldest frames
        are dropped, never the newest.
        """
        q: asyncio.Queue[str] = asyncio.Queue(maxsize=maxsize)
        sub = _Subscriber(asyncio.get_running_loop(), q, max(1, int(every)), bool(occupancy))
        with self._lock:
            self._subs.append(sub)
        return q

    def unsubscribe(self, q: asyncio.Queue[str]) -> None:
        """Stop sending frames to ``q``."""
        with self._lock:
            self._subs = [s for s in self._subs if s.queue is not q]

    def heartbeat(self) -> None:
        """The operator's client is alive (the dead-man timer of real sessions; no-op otherwise)."""
        fn = getattr(self.loop, "heartbeat", None)
        if fn is not None:
            fn()

    def state(self) -> dict[str, Any]:
        """Latest frame plus loop statistics (measured tick rate, command counters, status)."""
        err = getattr(self.loop, "error", None)
        age = getattr(self.loop, "heartbeat_age_s", None)
        with self._lock:
            iv = np.asarray(self._intervals, dtype=float)
            last = self._last
            if err is not None:
                status = "fault"
            elif last is None:
                status = "starting"
            else:
                status = "holding" if last["hold"] else "running"
            return {
                "status": status,
                "heartbeat_age_s": None if age is None else round(float(age()), 4),
                "frame": self._last,
                "command_seq": self._seq,
                "applied_seq": self._applied,
                "ticks": self._ticks,
                "rate_hz_measured": float(1.0 / iv.mean()) if iv.size else None,
                "tick_interval_p99_ms": float(np.percentile(iv, 99) * 1e3) if iv.size else None,
                "subscribers": len(self._subs),
                "loop_error": None if err is None else f"{type(err).__name__}: {err}",
            }


def _sparse_occupancy(occ: Any) -> dict[str, Any] | None:
    """Occupied cells (probability > 0.5) as flat indices in x, y, z order, with the grid shape."""
    if occ is None:
        return None
    a = np.asarray(occ)
    return {"shape": list(a.shape), "indices": np.flatnonzero(a.ravel() > 0.5).tolist()}


def _put_latest(q: asyncio.Queue[str], item: str) -> None:
    if item == "":
        while not q.empty():
            q.get_nowait()
    elif q.full():
        q.get_nowait()
    q.put_nowait(item)


class SessionManager:
    """Creates, finds and stops sessions (at most ``max_sessions`` at once)."""

    def __init__(
        self,
        backend: SessionBackend | None = None,
        max_sessions: int = 8,
        *,
        allow_real: bool = False,
        real_backend: SessionBackend | None = None,
    ) -> None:
        self.backend = backend or default_backend()
        self.real_backend: SessionBackend = real_backend or RealBackend()
        self.allow_real = allow_real
        self.max_sessions = max_sessions
        self._lock = threading.Lock()
        self._sessions: dict[str, Session] = {}
        self._robots: dict[str, str] = {}  # robot key -> session id ("" while opening)

    def start(self, workcell: Workcell, request: SessionRequest) -> Session:
        """Open and start a loop for the workcell.

        Raises:
            RuntimeError: ``max_sessions`` are running.
            RealRobotRefused: a real session on a manager without ``allow_real``.
            RobotInUse: another session drives the same robot.
        """
        key = None if request.real is None else robot_key(request.real)
        with self._lock:
            if key is not None and not self.allow_real:
                raise RealRobotRefused(
                    "real-robot sessions are off on this server; start it with"
                    " 'toolaware serve --allow-real-robot --token ...' (ServiceConfig.allow_real_robot)"
                )
            if len(self._sessions) >= self.max_sessions:
                raise RuntimeError(f"at most {self.max_sessions} sessions at once; stop one first")
            if key is not None:
                if key in self._robots:
                    raise RobotInUse(
                        f"robot {key} is driven by session {self._robots[key] or '(starting)'};"
                        " delete that session first"
                    )
                self._robots[key] = ""
            sid = secrets.token_hex(6)
        backend = self.backend if key is None else self.real_backend
        try:
            from toolaware_core.robot import load_robot

            names = load_robot(workcell).joint_names
            loop = backend.open(workcell, request)
        except BaseException:
            if key is not None:
                with self._lock:
                    self._robots.pop(key, None)
            raise
        label = getattr(backend, "model_label", None)
        s = Session(
            id=sid,
            request=request,
            workcell=workcell,
            backend=backend.name,
            loop=loop,
            joint_names=names,
            model=label(workcell, request) if label is not None else None,
        )
        with self._lock:
            self._sessions[sid] = s
            if key is not None:
                self._robots[key] = sid
        s.attach()
        return s

    def get(self, sid: str) -> Session | None:
        """The session with that id, or None."""
        with self._lock:
            return self._sessions.get(sid)

    def list(self) -> builtins.list[Session]:
        """Sessions in creation order."""
        with self._lock:
            return sorted(self._sessions.values(), key=lambda s: s.created_at)

    def stop(self, sid: str) -> bool:
        """Stop one session; False when there is none with that id."""
        with self._lock:
            s = self._sessions.pop(sid, None)
        if s is None:
            return False
        try:
            s.close()
        finally:
            if s.request.real is not None:
                with self._lock:
                    self._robots.pop(robot_key(s.request.real), None)
        return True

    def stop_all(self) -> None:
        """Stop every session."""
        for s in self.list():
            self.stop(s.id)

    def using_workcell(self, name: str) -> builtins.list[str]:
        """Ids of sessions running workcell ``name``."""
        return [s.id for s in self.list() if s.request.workcell_name == name]
