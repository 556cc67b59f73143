# ruff: noqa: F811  (pytest fixtures imported from test_service_support)
"""The real server: uvicorn in a thread (the studio's way), and ``toolaware bench api`` end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from websockets.sync.client import connect

from app.service import start_service_in_thread
from app.service.sessions import KinematicBackend
from tests.app.test_service_support import TOKEN, roots  # noqa: F401

ROOT = Path(__file__).resolve().parents[2]


def test_start_service_in_thread_serves_rest_and_stream(roots: tuple[Path, Path]) -> None:
    h = start_service_in_thread(
        "127.0.0.1",
        0,
        runs_root=roots[0],
        workcells_root=roots[1],
        token=TOKEN,
        session_backend=KinematicBackend(),
    )
    try:
        assert h.port > 0 and h.url.endswith(str(h.port))
        assert httpx.get(h.url + "/api/v1/health").json()["auth"] is True
        auth = {"Authorization": f"Bearer {TOKEN}"}
        sid = httpx.post(h.url + "/api/v1/sessions", json={"workcell": "cell"}, headers=auth).json()["id"]
        with connect(f"ws://127.0.0.1:{h.port}/api/v1/sessions/{sid}/stream?token={TOKEN}") as ws:
            ticks = [json.loads(ws.recv())["tick"] for _ in range(3)]
        assert ticks == sorted(ticks) and len(set(ticks)) == 3
        assert httpx.get(h.url + "/openapi.json").json()["info"]["title"] == "Toolaware service"
    finally:
        h.stop()
    assert not h.thread.is_alive()
    with pytest.raises(httpx.HTTPError):
        httpx.get(h.url + "/api/v1/health", timeout=1)


@pytest.mark.slow
def test_bench_api_prints_json() -> None:
    cmd = [sys.executable, "-m", "app", "bench", "api", "--json", "--commands", "15", "--stream-seconds", "1"]
    cmd += ["--window-seconds", "1", "--max-sessions", "2", "--backend", "kinematic"]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT, timeout=240)
    d = json.loads(out.stdout)
    lat = d["command_latency_ms"]
    assert lat["n"] + lat["not_seen_within_2s"] == 15 and 0 < lat["p50"] <= lat["p99"] <= lat["max"]
    assert d["stream_hz"] > 0 and d["sessions"] in (0, 1, 2) and d["sessions_steps"]
    k = d["sqlite_after_kill9"]
    assert k["integrity_check"] == "ok" and k["same_ids"] and k["records_after_restart"] == 2
    assert k["running_job_status_after_restart"] == "interrupted" and k["finished_job_status"] == "succeeded"
    assert "[bench api]" in out.stderr  # progress is shown


def test_serve_refuses_public_bind_without_token(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from app.cli import main

    monkeypatch.delenv("TOOLAWARE_TOKEN", raising=False)
    assert main(["serve", "--host", "0.0.0.0", "--max-seconds", "1"]) == 2
    assert "token" in capsys.readouterr().err


def test_shared_job_manager(roots: tuple[Path, Path]) -> None:
    from toolaware_core.jobs.errors import JobError
    from toolaware_core.jobs.manager import JobManager, JobManagerConfig

    mgr = JobManager(JobManagerConfig(runs_root=roots[0], workcells_root=roots[1], poll_s=0.05)).start()
    try:
        with pytest.raises(JobError, match="already managed"):
            JobManager(JobManagerConfig(runs_root=roots[0], workcells_root=roots[1]))
        h = start_service_in_thread("127.0.0.1", 0, runs_root=roots[0], workcells_root=roots[1], jobs=mgr)
        try:
            rec = mgr.submit("selftest", None, {"steps": 1})  # submitted by the studio ...
            got = httpx.get(f"{h.url}/api/v1/jobs/{rec.id}").json()  # ... seen by the API
            assert got["id"] == rec.id
        finally:
            h.stop()
        assert mgr.wait(rec.id, 60).status == "succeeded"  # the shared manager outlives the service
    finally:
        mgr.stop()
