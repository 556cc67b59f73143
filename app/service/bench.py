"""``toolaware bench api``: command latency, stream rate, concurrent sessions, SQLite after kill -9.

The service runs as its own process (``python -m app serve``) on loopback, as a user would run
it; this process is the client (httpx for REST, ``websockets`` for the stream).

- ``command_latency_ms``: time from sending ``PUT /sessions/{id}/target`` to receiving the first
  stream frame whose ``applied_seq`` shows that command (includes waiting for the next control tick,
  so at 50 Hz it is bounded below by 0 and above by about 20 ms plus transport).
- ``frame_to_client_ms``: from a frame being made (after its control tick) to its arrival at the
  client: the service's own share of the latency (JSON, event loop, WebSocket, loopback).
- ``stream_hz``: frames per second received on one session's stream at ``every=1``.
- ``sessions``: the largest number of concurrent sessions whose streams all delivered at least
  95 % of the control rate over the measuring window (tried 1, 2, 4, ... up to the maximum).
- ``sqlite_after_kill9``: a job runs, the server gets SIGKILL, the database is checked
  (``PRAGMA integrity_check``), the server restarts, and the records must all be back with the
  running job marked ``interrupted``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from websockets.sync.client import ClientConnection, connect

REPO_ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class ApiBenchConfig:
    """Sizes of the API benchmark."""

    commands: int = 200
    """Target commands sent to measure latency."""
    stream_s: float = 5.0
    """Window for measuring one session's stream rate [s]."""
    sessions_window_s: float = 4.0
    """Window for measuring each concurrent-session step [s]."""
    max_sessions: int = 16
    """Largest number of concurrent sessions tried."""
    backend: str = "auto"
    """Session backend of the server: auto, mujoco or kinematic."""
    kill9: bool = True
    """Run the kill -9 / SQLite check."""


def _log(msg: str) -> None:
    print(f"[bench api] {msg}", file=sys.stderr, flush=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Server:
    """``python -m app serve`` as a child process on a free loopback port."""

    def __init__(self, runs: Path, workcells: Path, backend: str, max_sessions: int) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        cmd = [sys.executable, "-m", "app", "serve", "--port", str(self.port), "--runs", str(runs)]
        cmd += [
            "--workcells",
            str(workcells),
            "--session-backend",
            backend,
            "--max-sessions",
            str(max_sessions),
        ]
        self.log = (runs.parent / f"server-{self.port}.log").open("wb")
        self.proc = subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(self.url + "/api/v1/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the service did not start (see {self.log.name})")
            time.sleep(0.1)
        self.http = httpx.Client(base_url=self.url, timeout=10)

    def stop(self, sig: int = signal.SIGTERM) -> None:
        self.http.close()
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


class _StreamReader:
    """Reads one session's stream in a thread; records receive times and applied command numbers."""

    def __init__(self, ws_url: str) -> None:
        self.ws: ClientConnection = connect(ws_url, open_timeout=10, max_size=None)
        self.cond = threading.Condition()
        self.times: list[float] = []
        self.applied = 0
        self.applied_at: dict[int, float] = {}
        self.transport_ms: list[float] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            for msg in self.ws:
                t = time.perf_counter()
                wall = time.time()
                frame = json.loads(msg)
                seq = int(frame["applied_seq"])
                with self.cond:
                    self.times.append(t)
                    self.transport_ms.append((wall - float(frame["stamp"])) * 1e3)
                    if seq > self.applied:
                        for s in range(self.applied + 1, seq + 1):
                            self.applied_at[s] = t
                        self.applied = seq
                        self.cond.notify_all()
        except Exception:
            pass

    def wait_applied(self, seq: int, timeout: float = 2.0) -> float | None:
        with self.cond:
            self.cond.wait_for(lambda: self.applied >= seq, timeout=timeout)
            return self.applied_at.get(seq)

    def close(self) -> None:
        self.ws.close()
        self.thread.join(timeout=5)


def _start_session(srv: _Server) -> str:
    r = srv.http.post("/api/v1/sessions", json={"workcell": "bench"})
    r.raise_for_status()
    return str(r.json()["id"])


def _latency_and_stream(srv: _Server, cfg: ApiBenchConfig) -> dict[str, Any]:
    sid = _start_session(srv)
    info = srv.http.get(f"/api/v1/sessions/{sid}").json()
    reader = _StreamReader(f"ws://127.0.0.1:{srv.port}/api/v1/sessions/{sid}/stream")
    time.sleep(0.5)
    rng = np.random.default_rng(0)
    lat: list[float] = []
    lost = 0
    for i in range(cfg.commands):
        xyz = [0.45 + 0.05 * (i % 2), 0.05 * ((i // 2) % 3 - 1), 0.40]
        t0 = time.perf_counter()
        seq = int(
            srv.http.put(f"/api/v1/sessions/{sid}/target", json={"xyz": xyz, "rpy": [3.14159, 0, 0]}).json()[
                "seq"
            ]
        )
        t_seen = reader.wait_applied(seq)
        if t_seen is None:
            lost += 1
        else:
            lat.append((t_seen - t0) * 1e3)
        time.sleep(float(rng.uniform(0.0, 0.03)))  # desynchronize from the control tick
        if (i + 1) % 50 == 0:
            _log(f"latency: {i + 1}/{cfg.commands} commands")
    _log(f"stream: measuring {cfg.stream_s:g} s")
    with reader.cond:
        n0 = len(reader.times)
    time.sleep(cfg.stream_s)
    with reader.cond:
        ts = np.asarray(reader.times[n0:])
        tr = np.asarray(reader.transport_ms)
    reader.close()
    srv.http.delete(f"/api/v1/sessions/{sid}")
    a = np.asarray(lat)
    iv = np.diff(ts) * 1e3
    return {
        "session_backend": info["backend"],
        "rate_hz": info["rate_hz"],
        "command_latency_ms": {
            "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)),
            "mean": float(a.mean()),
            "max": float(a.max()),
            "n": int(a.size),
            "not_seen_within_2s": lost,
        },
        "frame_to_client_ms": {"p50": float(np.percentile(tr, 50)), "p99": float(np.percentile(tr, 99))},
        "stream_hz": float((ts.size - 1) / (ts[-1] - ts[0])) if ts.size > 1 else 0.0,
        "stream_interval_ms": {"p50": float(np.percentile(iv, 50)), "p99": float(np.percentile(iv, 99))}
        if iv.size
        else None,
    }


def _sessions(srv: _Server, cfg: ApiBenchConfig, rate_hz: float) -> tuple[int, list[dict[str, Any]]]:
    held = 0
    steps: list[dict[str, Any]] = []
    n = 1
    while n <= cfg.max_sessions:
        _log(f"sessions: trying {n} concurrent")
        sids = [_start_session(srv) for _ in range(n)]
        readers = [_StreamReader(f"ws://127.0.0.1:{srv.port}/api/v1/sessions/{s}/stream") for s in sids]
        time.sleep(1.0)
        starts = []
        for r in readers:
            with r.cond:
                starts.append(len(r.times))
        time.sleep(cfg.sessions_window_s)
        rates = []
        for r, k in zip(readers, starts):
            with r.cond:
                ts = np.asarray(r.times[k:])
            rates.append(float((ts.size - 1) / (ts[-1] - ts[0])) if ts.size > 1 else 0.0)
        server_hz = [srv.http.get(f"/api/v1/sessions/{s}").json()["rate_hz_measured"] for s in sids]
        for r in readers:
            r.close()
        for s in sids:
            srv.http.delete(f"/api/v1/sessions/{s}")
        ok = min(rates) >= 0.95 * rate_hz
        steps.append(
            {
                "sessions": n,
                "min_hz": min(rates),
                "mean_hz": float(np.mean(rates)),
                "server_min_hz": min(float(h or 0.0) for h in server_hz),
                "held": ok,
            }
        )
        if not ok:
            break
        held = n
        n *= 2
    return held, steps


def _kill9(tmp: Path, workcells: Path) -> dict[str, Any]:
    runs = tmp / "runs-kill9"
    srv = _Server(runs, workcells, "kinematic", 1)
    done = srv.http.post(
        "/api/v1/jobs", json={"kind": "selftest", "params": {"steps": 3, "step_seconds": 0.01}}
    ).json()
    _wait(lambda: srv.http.get(f"/api/v1/jobs/{done['id']}").json()["status"] == "succeeded")
    job = srv.http.post(
        "/api/v1/jobs", json={"kind": "selftest", "params": {"steps": 10000, "step_seconds": 0.02}}
    ).json()
    _wait(lambda: srv.http.get(f"/api/v1/jobs/{job['id']}").json()["fraction"] > 0.001)
    pid = srv.http.get(f"/api/v1/jobs/{job['id']}").json()["pid"]
    _log("kill9: SIGKILL to the server while a job writes progress")
    srv.stop(signal.SIGKILL)
    db = sqlite3.connect(runs / "jobs.sqlite")
    integrity = db.execute("PRAGMA integrity_check").fetchone()[0]
    before = {r[0]: r[1] for r in db.execute("SELECT id, status FROM jobs")}
    db.close()
    srv2 = _Server(runs, workcells, "kinematic", 1)
    after = {j["id"]: j["status"] for j in srv2.http.get("/api/v1/jobs").json()}
    srv2.stop()
    orphan_gone = _wait(lambda: not Path(f"/proc/{pid}").exists(), timeout=10, fail=False)
    return {
        "integrity_check": integrity,
        "records_before_restart": len(before),
        "records_after_restart": len(after),
        "same_ids": sorted(before) == sorted(after),
        "finished_job_status": after.get(done["id"]),
        "running_job_status_after_restart": after.get(job["id"]),
        "orphan_child_terminated": bool(orphan_gone),
    }


def _wait(fn: Callable[[], bool], timeout: float = 30.0, fail: bool = True) -> bool:
    deadline = time.monotonic() + timeout
    while not fn():
        if time.monotonic() > deadline:
            if fail:
                raise RuntimeError("bench api: a condition was not met in time")
            return False
        time.sleep(0.05)
    return True


def bench_api(cfg: ApiBenchConfig, workcell_path: Path) -> dict[str, Any]:
    """Run the whole benchmark; returns the JSON-ready result."""
    with tempfile.TemporaryDirectory(prefix="toolaware-bench-api-") as d:
        tmp = Path(d)
        workcells = tmp / "workcells"
        workcells.mkdir()
        (workcells / "bench.yaml").write_text(Path(workcell_path).read_text())
        srv = _Server(tmp / "runs", workcells, cfg.backend, cfg.max_sessions)
        try:
            out = _latency_and_stream(srv, cfg)
            held, steps = _sessions(srv, cfg, float(out["rate_hz"]))
        finally:
            srv.stop()
        out["sessions"] = held
        out["sessions_steps"] = steps
        if cfg.kill9:
            out["sqlite_after_kill9"] = _kill9(tmp, workcells)
    out["goals"] = {"command_latency_p99_ms": 30.0, "stream_hz": out["rate_hz"]}
    out["cpu_count"] = os.cpu_count()
    out["load_average_1min"] = os.getloadavg()[0]  # the machine is shared: say how busy it was
    return out
