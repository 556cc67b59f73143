# ruff: noqa: F811  (pytest fixtures imported from test_service_support)
"""Session endpoints and the WebSocket stream, on the model-free kinematic backend."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from tests.app.test_service_support import client, roots, wait_for  # noqa: F401
from toolaware_core.robot import load_robot
from toolaware_core.workcell import load_workcell

S = "/api/v1/sessions"


def _start(client: TestClient) -> dict:
    r = client.post(S, json={"workcell": "cell"})
    assert r.status_code == 201, r.text
    return r.json()


def test_start_state_and_target_tracking(client: TestClient, roots) -> None:
    info = _start(client)
    assert info["backend"] == "kinematic" and info["rate_hz"] == 50.0 and len(info["joint_names"]) == 6
    assert info["model"].startswith("none")
    assert [s["id"] for s in client.get(S).json()] == [info["id"]]
    st = wait_for(lambda: (s := client.get(f"{S}/{info['id']}").json())["ticks"] > 5 and s)
    frame = st["frame"]
    # independent check of the reported EE pose: pinocchio FK of the reported q
    robot = load_robot(load_workcell(roots[1] / "cell.yaml"))
    np.testing.assert_allclose(frame["ee_xyz"], robot.fk(np.array(frame["q"]))[:3, 3], atol=1e-5)
    target = [0.45, 0.1, 0.4]
    ee0 = np.array(frame["ee_xyz"])
    seq = client.put(f"{S}/{info['id']}/target", json={"xyz": target, "rpy": [3.14159, 0, 0]}).json()["seq"]
    assert seq == 1
    st = wait_for(lambda: (s := client.get(f"{S}/{info['id']}").json())["applied_seq"] >= 1 and s)
    np.testing.assert_allclose(st["frame"]["target_xyz"], target, atol=1e-6)

    def closer() -> bool:
        f = client.get(f"{S}/{info['id']}").json()["frame"]
        return np.linalg.norm(np.array(f["ee_xyz"]) - target) < 0.5 * np.linalg.norm(ee0 - target)

    wait_for(closer, timeout=20)
    m = client.put(f"{S}/{info['id']}/mode", json={"mode": "engage"}).json()["seq"]
    t = client.put(f"{S}/{info['id']}/tool", json={"size": [0.1, 0.1, 0.2], "offset": [0, 0, 0.1]}).json()[
        "seq"
    ]
    assert (m, t) == (2, 3)
    f = wait_for(lambda: (s := client.get(f"{S}/{info['id']}").json())["applied_seq"] >= 3 and s)["frame"]
    assert f["mode"] == "engage" and f["tool"] == {"size": [0.1, 0.1, 0.2], "offset": [0.0, 0.0, 0.1]}
    assert f["branch"] == "ik" and f["v_body"] is None  # no critic without a model: said, not invented
    assert client.delete(f"{S}/{info['id']}").status_code == 204
    assert client.get(f"{S}/{info['id']}").status_code == 404


def test_stream_full_rate_downsampled_and_occupancy(client: TestClient) -> None:
    info = _start(client)
    with client.websocket_connect(f"{S}/{info['id']}/stream") as ws:
        ticks = [ws.receive_json()["tick"] for _ in range(6)]
    assert all(b - a == 1 for a, b in zip(ticks, ticks[1:]))  # every control tick
    with client.websocket_connect(f"{S}/{info['id']}/stream?every=5&occupancy=true") as ws:
        frames = [ws.receive_json() for _ in range(3)]
    assert [b["tick"] - a["tick"] for a, b in zip(frames, frames[1:])] == [5, 5]
    assert "occupancy" in frames[0] and frames[0]["occupancy"] is None
    for key in ("v_body", "v_tool", "branch", "latency_ms", "applied_seq", "q", "ee_xyz"):
        assert key in frames[0]
    with client.websocket_connect(f"{S}/{info['id']}/stream") as ws:
        ws.receive_json()
        client.delete(f"{S}/{info['id']}")
        with pytest.raises(WebSocketDisconnect) as e:
            while True:
                ws.receive_json()
        assert e.value.code == 1000


def test_session_errors(client: TestClient) -> None:
    assert client.post(S, json={"workcell": "missing"}).status_code == 404
    assert client.post(S, json={"workcell": "cell", "model": "../../etc/passwd"}).status_code == 422
    assert client.post(S, json={"workcell": "cell", "model": "nope.pt"}).status_code == 422
    assert client.post(S, json={"workcell": "cell", "driver": "real"}).status_code == 422
    for verb, path, body in [
        ("get", "", None),
        ("put", "/target", {"xyz": [0.4, 0, 0.4]}),
        ("put", "/mode", {"mode": "engage"}),
        ("put", "/tool", {"size": [0.1, 0.1, 0.1], "offset": [0, 0, 0]}),
        ("delete", "", None),
    ]:
        r = client.request(verb, f"{S}/nope{path}", json=body)
        assert r.status_code == 404, (verb, path)
    with pytest.raises(WebSocketDisconnect) as e, client.websocket_connect(f"{S}/nope/stream") as ws:
        ws.receive_json()
    assert e.value.code == 4404
    sid = _start(client)["id"]
    for bad in ({"xyz": [0.4, 0]}, {"xyz": [9, 0, 0]}, {"xyz": [0.4, 0, 0.4], "rpy": [0, 0, 99]}, {}):
        assert client.put(f"{S}/{sid}/target", json=bad).status_code == 422, bad
    assert client.put(f"{S}/{sid}/target", content=b'{"xyz": [NaN, 0, 0]}').status_code == 422
    assert client.put(f"{S}/{sid}/mode", json={"mode": "careful"}).status_code == 422
    assert client.put(f"{S}/{sid}/tool", json={"size": [0, 0.1, 0.1], "offset": [0, 0, 0]}).status_code == 422
    _start(client), _start(client)  # max_sessions = 3 in the fixture
    r = client.post(S, json={"workcell": "cell"})
    assert r.status_code == 429 and "at most 3" in r.json()["detail"]
