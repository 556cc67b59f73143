# ruff: noqa: F811  (pytest fixtures imported from test_service_support)
"""Access control: loopback by default, a token for other binds, checked on mutations and streams."""

from __future__ import annotations

from pathlib import Path

import pytest
from starlette.websockets import WebSocketDisconnect

from app.service.config import ServiceConfig, ServiceConfigError, is_loopback, token_from_env
from tests.app.test_service_support import TOKEN, make_client, roots  # noqa: F401


def test_non_loopback_needs_token(monkeypatch: pytest.MonkeyPatch) -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2") and not is_loopback("example.org")
    with pytest.raises(ServiceConfigError, match="host"):
        ServiceConfig(host="0.0.0.0")
    with pytest.raises(ServiceConfigError, match="token"):
        ServiceConfig(host="0.0.0.0", token="short")
    assert ServiceConfig(host="0.0.0.0", token=TOKEN).token == TOKEN
    monkeypatch.setenv("TOOLAWARE_TOKEN", "from-the-env-123")
    assert token_from_env(None) == "from-the-env-123" and token_from_env("given-token") == "given-token"


def test_token_on_mutations_and_stream(roots: tuple[Path, Path]) -> None:  # noqa: F811
    good = {"Authorization": f"Bearer {TOKEN}"}
    bad = {"Authorization": "Bearer wrong-token-xyz"}
    with make_client(roots, token=TOKEN) as c:
        assert c.get("/api/v1/health").json()["auth"] is True
        assert c.get("/api/v1/workcells").status_code == 200  # reads stay open
        body = {"kind": "selftest", "params": {"steps": 1}}
        assert c.post("/api/v1/jobs", json=body).status_code == 401
        assert c.post("/api/v1/jobs", json=body, headers=bad).status_code == 401
        assert c.post("/api/v1/jobs", json=body, headers={"Authorization": TOKEN}).status_code == 401
        assert c.post("/api/v1/jobs", json=body, headers=good).status_code == 201
        wc = c.get("/api/v1/workcells/cell").json()["workcell"]
        assert c.put("/api/v1/workcells/x", json=wc).status_code == 401
        assert c.delete("/api/v1/workcells/cell").status_code == 401
        assert c.post("/api/v1/sessions", json={"workcell": "cell"}).status_code == 401
        sid = c.post("/api/v1/sessions", json={"workcell": "cell"}, headers=good).json()["id"]
        assert c.put(f"/api/v1/sessions/{sid}/target", json={"xyz": [0.4, 0, 0.4]}).status_code == 401
        assert c.put(f"/api/v1/sessions/{sid}/mode", json={"mode": "engage"}).status_code == 401
        assert c.delete(f"/api/v1/sessions/{sid}").status_code == 401
        with (
            pytest.raises(WebSocketDisconnect) as e,
            c.websocket_connect(f"/api/v1/sessions/{sid}/stream") as ws,
        ):
            ws.receive_json()
        assert e.value.code == 4401
        with c.websocket_connect(f"/api/v1/sessions/{sid}/stream?token={TOKEN}") as ws:
            assert "tick" in ws.receive_json()
        with c.websocket_connect(f"/api/v1/sessions/{sid}/stream", headers=good) as ws:
            assert "tick" in ws.receive_json()
        assert c.delete(f"/api/v1/sessions/{sid}", headers=good).status_code == 204


def test_protect_reads(roots: tuple[Path, Path]) -> None:  # noqa: F811
    with pytest.raises(ServiceConfigError, match="protect_reads"):
        ServiceConfig(protect_reads=True)
    with make_client(roots, token=TOKEN, protect_reads=True) as c:
        assert c.get("/api/v1/workcells").status_code == 401
        assert c.get("/api/v1/jobs").status_code == 401
        ok = c.get("/api/v1/workcells", headers={"Authorization": f"Bearer {TOKEN}"})
        assert ok.status_code == 200 and ok.json()[0]["name"] == "cell"
