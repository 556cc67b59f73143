# ruff: noqa: F811  (pytest fixtures imported from test_service_support)
"""A session on the real runtime: MuJoCo ``LiveSim`` with the tool-aware controller behind the API."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.service.app import create_app
from app.service.config import ServiceConfig
from app.service.sessions import MujocoBackend
from tests.app.test_service_support import roots, wait_for  # noqa: F401

pytest.importorskip("mujoco")
S = "/api/v1/sessions"


@pytest.mark.slow
def test_mujoco_session_streams_critic_values_and_obeys_commands(roots: tuple[Path, Path]) -> None:
    cfg = ServiceConfig(runs_root=roots[0], workcells_root=roots[1])
    with TestClient(create_app(cfg, session_backend=MujocoBackend())) as c:
        r = c.post(S, json={"workcell": "cell", "scenario": "nonexistent"})
        assert r.status_code == 422 and "scenario" in r.text
        info = c.post(S, json={"workcell": "cell"}).json()
        assert info["backend"] == "mujoco" and info["model"]  # a bundle path or "untrained ..."
        sid = info["id"]
        wait_for(lambda: c.get(f"{S}/{sid}").json()["ticks"] > 10, timeout=60)
        with c.websocket_connect(f"{S}/{sid}/stream?occupancy=true") as ws:
            frames = [ws.receive_json() for _ in range(5)]
        f = frames[-1]
        assert all(b["tick"] - a["tick"] == 1 for a, b in zip(frames, frames[1:]))
        for v in (f["v_body"], f["v_tool"]):
            assert v is None or 0.0 <= v <= 1.0
        assert f["branch"] in ("ik", "rl", "hold") and f["latency_ms"] > 0
        assert f["occupancy"]["shape"] == [12, 20, 12]
        assert all(0 <= i < 12 * 20 * 12 for i in f["occupancy"]["indices"])
        target = [0.45, 0.1, 0.4]
        seq = c.put(f"{S}/{sid}/target", json={"xyz": target, "rpy": [math.pi, 0, 0]}).json()["seq"]
        m = c.put(f"{S}/{sid}/mode", json={"mode": "engage"}).json()["seq"]
        st = wait_for(lambda: (s := c.get(f"{S}/{sid}").json())["applied_seq"] >= m and s, timeout=30)
        assert seq < m and st["frame"]["mode"] == "engage"
        np.testing.assert_allclose(st["frame"]["target_xyz"], target, atol=1e-6)
        assert c.delete(f"{S}/{sid}").status_code == 204
