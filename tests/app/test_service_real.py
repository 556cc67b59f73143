# ruff: noqa: F811  (pytest fixtures imported from test_service_support)
"""Real-robot sessions through the API against the fake IndyDCP3 controller and a recorded cloud."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketTestSession
from starlette.websockets import WebSocketDisconnect

pytest.importorskip("grpc", reason="the Indy driver needs grpcio: pip install 'toolaware[indy]'")
pytest.importorskip("neuromeka", reason="the Indy driver needs neuromeka: pip install 'toolaware[indy]'")

from app.service.config import ServiceConfig, ServiceConfigError  # noqa: E402
from tests.app.test_service_support import TOKEN, make_client, roots, wait_for  # noqa: E402, F401
from toolaware_core.drivers.fake_indy import FakeIndyController  # noqa: E402
from toolaware_core.drivers.synthetic import write_recorded_cloud  # noqa: E402
from toolaware_core.workcell import load_workcell  # noqa: E402

S = "/api/v1/sessions"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def fake() -> Iterator[FakeIndyController]:
    f = FakeIndyController().start()
    yield f
    f.stop()


@pytest.fixture
def client(roots: tuple[Path, Path]) -> Iterator[TestClient]:
    """A server with real sessions on, a token, and a small recorded cloud at ``runs/cloud.npz``."""
    wc = load_workcell(roots[1] / "cell.yaml")
    write_recorded_cloud(wc, roots[0] / "cloud.npz")
    with make_client(roots, token=TOKEN, allow_real_robot=True, max_sessions=4) as c:
        yield c


def _body(fake: FakeIndyController, **kw: Any) -> dict[str, Any]:
    return {"workcell": "cell", "driver": "real", "robot_ip": fake.address, "camera": "recorded:cloud.npz",
            "controller": "ik", "rpc_timeout_ms": 2000, **kw}  # fmt: skip


def _start(c: TestClient, fake: FakeIndyController, **kw: Any) -> dict[str, Any]:
    r = c.post(S, json=_body(fake, **kw), headers=AUTH)
    assert r.status_code == 201, r.text
    return r.json()


def _frames_until(ws: WebSocketTestSession, ok: Callable[[dict[str, Any]], bool], beat: bool, n: int = 1500):
    """Read frames (sending a heartbeat message after each one when ``beat``) until ``ok(frame)``."""
    for _ in range(n):  # 30 s of frames at 50 Hz: a generous bound, not a timing check
        f = ws.receive_json()
        if beat:
            ws.send_text("hb")
        if ok(f):
            return f
    raise AssertionError("no such frame")


def test_dry_run_session_streams_applies_target_holds_without_heartbeat(client: TestClient, fake) -> None:
    info = _start(client, fake, heartbeat_timeout_s=1.0)
    sid = info["id"]
    assert info["backend"] == "real" and info["driver"] == "real" and info["model"].startswith("none")
    assert info["real"]["dry_run"] is True and info["real"]["speed_scale"] == 0.5  # safe defaults
    assert info["real"]["camera"] == "recorded:cloud.npz"
    loop = client.app.state.ctx.sessions.get(sid).loop  # type: ignore[attr-defined]
    with client.websocket_connect(f"{S}/{sid}/stream", headers=AUTH) as ws:
        f = _frames_until(ws, lambda f: not f["hold"], beat=True)
        for key in (
            "q",
            "q_des",
            "branch",
            "v_body",
            "v_tool",
            "timings",
            "latency_ms",
            "hold",
            "fault",
            "sent",
        ):
            assert key in f, key
        assert f["branch"] == "ik" and f["sent"] is False and len(f["q"]) == 6
        assert {"read_ms", "tick_ms", "total_ms"} <= set(f["timings"])
        # a target command reaches the loop; the controller steps toward it (one speed-limited step)
        target = (np.array(f["ee_xyz"]) + [0.0, 0.1, -0.05]).tolist()
        seq = client.put(f"{S}/{sid}/target", json={"xyz": target, "rpy": f["ee_rpy"]}, headers=AUTH).json()[
            "seq"
        ]
        f = _frames_until(ws, lambda f: f["applied_seq"] >= seq and not f["hold"], beat=True)
        np.testing.assert_allclose(f["target_xyz"], target, atol=1e-6)
        assert not np.allclose(f["q_des"], f["q"])  # a command was computed (dry run: q stays)
        m = client.put(f"{S}/{sid}/mode", json={"mode": "engage"}, headers=AUTH).json()["seq"]
        f = _frames_until(ws, lambda f: f["applied_seq"] >= m, beat=True)
        assert f["mode"] == "engage"
        # the client goes silent (the stream keeps being read): the dead-man rule holds the arm
        f = _frames_until(ws, lambda f: f["hold"], beat=False)
        assert f["fault"] == "deadman_heartbeat" and f["branch"] == "hold" and "heartbeat" in f["message"]
        # a read without the token is no heartbeat; the status says why the arm stands
        st = client.get(f"{S}/{sid}").json()
        assert st["status"] == "holding" and st["frame"]["hold_reason"] == "deadman_heartbeat"
        assert st["heartbeat_age_s"] > 1.0
        # an explicit heartbeat (then stream messages) resumes
        hb = client.post(f"{S}/{sid}/heartbeat", headers=AUTH)
        assert hb.status_code == 200 and hb.json()["heartbeat_timeout_s"] == 1.0
        _frames_until(ws, lambda f: not f["hold"], beat=True)
        # deleting the session stops the loop, closes the driver and ends the stream
        assert client.delete(f"{S}/{sid}", headers=AUTH).status_code == 204
        with pytest.raises(WebSocketDisconnect) as e:
            while True:
                ws.receive_json()
        assert e.value.code == 1000
    assert loop.closed and not loop.running and loop.error is None
    assert client.get(f"{S}/{sid}").status_code == 404
    assert set(fake.calls) == {"GetControlData"} and not fake.moves  # a dry run only ever read


def test_streaming_session_sends_and_delete_stops_teleop(client: TestClient, fake) -> None:
    info = _start(client, fake, dry_run=False, heartbeat_timeout_s=5.0)
    assert info["real"]["dry_run"] is False
    wait_for(lambda: len(fake.moves) >= 3, timeout=30)
    assert client.post(S, json=_body(fake), headers=AUTH).status_code == 409  # one session per robot
    assert client.delete(f"{S}/{info['id']}", headers=AUTH).status_code == 204
    assert fake.calls[-2:] == ["StopMotion", "StopTeleOp"] and fake.op_state == "OP_IDLE"
    assert _start(client, fake)["id"]  # the robot is free again


def test_dropped_controller_is_a_fault(client: TestClient, fake) -> None:
    sid = _start(client, fake, heartbeat_timeout_s=5.0)["id"]
    wait_for(lambda: client.get(f"{S}/{sid}", headers=AUTH).json()["ticks"] >= 2)
    fake.stop()
    st = wait_for(lambda: (s := client.get(f"{S}/{sid}", headers=AUTH).json())["status"] == "fault" and s)
    assert st["loop_error"].startswith("RobotConnectionError") and fake.address in st["loop_error"]
    assert st["frame"]["hold"] and st["frame"]["fault"] == "driver"
    loop = client.app.state.ctx.sessions.get(sid).loop  # type: ignore[attr-defined]
    wait_for(lambda: loop.closed)
    assert client.delete(f"{S}/{sid}", headers=AUTH).status_code == 204


def test_refused_without_opt_in_and_bad_requests(
    roots: tuple[Path, Path], client: TestClient, fake, monkeypatch: pytest.MonkeyPatch
) -> None:
    with make_client((roots[0].parent / "runs2", roots[1]), token=TOKEN) as c:
        r = c.post(S, json=_body(fake), headers=AUTH)
        assert r.status_code == 403 and "--allow-real-robot" in r.json()["detail"]
        assert c.get("/api/v1/health").json()["real_robot"] is False
    with pytest.raises(ServiceConfigError, match="allow_real_robot.*token"):
        ServiceConfig(allow_real_robot=True)
    from app.cli import main

    monkeypatch.delenv("TOOLAWARE_TOKEN", raising=False)
    assert main(["serve", "--allow-real-robot", "--max-seconds", "0"]) == 2  # no token: refused at start
    assert client.get("/api/v1/health").json()["real_robot"] is True
    assert client.post(S, json=_body(fake)).status_code == 401  # the token, even on loopback
    bad: list[dict[str, Any]] = [
        {"robot_ip": None},  # required
        {"robot_ip": "127.0.0.1:99999"},
        {"camera": "recorded:../../etc/passwd"},
        {"camera": "recorded:missing.npz"},
        {"camera": "webcam"},
        {"speed_scale": 1.5},
        {"heartbeat_timeout_s": 0},
        {"scenario": "free"},  # a sim field
        {"model": "x.pt"},  # no bundle for the ik controller
    ]
    for kw in bad:
        r = client.post(S, json=_body(fake, **kw), headers=AUTH)
        assert r.status_code == 422, (kw, r.text)
    r = client.post(S, json={"workcell": "cell", "dry_run": False}, headers=AUTH)
    assert r.status_code == 422 and "only for driver 'real'" in r.text
    fake.stop()
    r = client.post(S, json=_body(fake, rpc_timeout_ms=200), headers=AUTH)
    assert r.status_code == 502 and "Robot" in r.json()["detail"]
    assert client.get(S).json() == []


def test_real_loop_history_and_diagnostics(roots: tuple[Path, Path], fake) -> None:
    """The two RealLoop additions sessions use: a bounded tick history and the controller's diagnostics."""
    from toolaware_core.control.registry import make_controller
    from toolaware_core.drivers.indy import IndyConfig, IndyDriver
    from toolaware_core.drivers.real_loop import RealLoop, RealLoopConfig
    from toolaware_core.drivers.recorded import RecordedCloudSource
    from toolaware_core.errors import ToolawareError

    wc = load_workcell(roots[1] / "cell.yaml")
    cloud = write_recorded_cloud(wc, roots[0] / "c.npz")
    with IndyDriver(IndyConfig(fake.address, timeout_s=2.0)) as drv:
        drv.connect(stream=False)
        cfg = RealLoopConfig(dry_run=True, realtime=False, max_ticks=10, history=4)
        loop = RealLoop(wc, drv, RecordedCloudSource(cloud), make_controller("ik", wc), cfg)
        rep = loop.run()
    assert [r.tick for r in loop.ticks] == [6, 7, 8, 9] and rep["ticks"] == 4
    assert all(r.diag is not None and r.diag.branch == r.branch for r in loop.ticks)
    with pytest.raises(ToolawareError, match="history"):
        RealLoopConfig(history=0)
