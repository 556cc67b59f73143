# ruff: noqa: F811  (pytest fixtures imported from test_service_support)
"""Workcell endpoints: list, get, create or replace (validated), delete (refused while in use)."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from tests.app.test_service_support import client, roots, wait_for  # noqa: F401
from toolaware_core.workcell import load_workcell, workcell_hash, workcell_to_dict


def test_list_and_get(client: TestClient, roots: tuple[Path, Path]) -> None:
    wc = load_workcell(roots[1] / "cell.yaml")
    lst = client.get("/api/v1/workcells").json()
    assert [w["name"] for w in lst] == ["cell"]
    assert lst[0]["grid_shape"] == [12, 20, 12] and lst[0]["hash"] == workcell_hash(wc)
    d = client.get("/api/v1/workcells/cell").json()
    assert d["workcell"] == workcell_to_dict(wc) and d["in_use_by_jobs"] == []


def test_get_errors(client: TestClient) -> None:
    assert client.get("/api/v1/workcells/nope").status_code == 404
    assert client.get("/api/v1/workcells/a..b").status_code == 422
    assert client.get("/api/v1/workcells/%2E%2E%2Fetc").status_code in (404, 422)


def test_create_replace_and_validation(client: TestClient, roots: tuple[Path, Path]) -> None:
    body = client.get("/api/v1/workcells/cell").json()["workcell"]
    r = client.put("/api/v1/workcells/copy", json=body)
    assert r.status_code == 201, r.text
    assert load_workcell(roots[1] / "copy.yaml") == load_workcell(roots[1] / "cell.yaml")
    body["name"] = "renamed cell"
    r = client.put("/api/v1/workcells/copy", json=body)
    assert r.status_code == 200 and r.json()["title"] == "renamed cell"
    before = (roots[1] / "copy.yaml").read_text()
    bad = dict(body, workspace=dict(body["workspace"], resolution=0.07))
    r = client.put("/api/v1/workcells/copy", json=bad)
    assert r.status_code == 422
    err = r.json()["detail"][0]
    assert err["loc"] == ["body", "workspace", "resolution"] and "0.07" in err["msg"]
    assert (roots[1] / "copy.yaml").read_text() == before  # nothing saved is lost
    r = client.put("/api/v1/workcells/copy", json=dict(body, colour="red"))
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "colour"]
    r = client.put(
        "/api/v1/workcells/copy", json=dict(body, robot=dict(body["robot"], model="../../evil.urdf"))
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:3] == ["body", "robot", "model"]
    assert client.put("/api/v1/workcells/copy", json=[1, 2]).status_code == 422
    assert client.put("/api/v1/workcells/..", json=body).status_code in (404, 405, 422)


def test_delete_and_in_use(client: TestClient, roots: tuple[Path, Path]) -> None:
    body = client.get("/api/v1/workcells/cell").json()["workcell"]
    assert client.put("/api/v1/workcells/tmp", json=body).status_code == 201
    assert client.delete("/api/v1/workcells/tmp").status_code == 204
    assert not (roots[1] / "tmp.yaml").exists()
    assert client.delete("/api/v1/workcells/tmp").status_code == 404
    # in use by a running job
    job = client.post(
        "/api/v1/jobs", json={"kind": "selftest", "workcell": "cell", "params": {"steps": 2000}}
    ).json()
    r = client.delete("/api/v1/workcells/cell")
    assert r.status_code == 409 and job["id"] in r.json()["detail"]
    client.delete(f"/api/v1/jobs/{job['id']}")
    wait_for(lambda: client.get(f"/api/v1/jobs/{job['id']}").json()["status"] == "cancelled")
    # in use by a session
    s = client.post("/api/v1/sessions", json={"workcell": "cell"}).json()
    r = client.delete("/api/v1/workcells/cell")
    assert r.status_code == 409 and s["id"] in r.json()["detail"]
    assert client.get("/api/v1/workcells/cell").json()["in_use_by_sessions"] == [s["id"]]
    assert client.delete(f"/api/v1/sessions/{s['id']}").status_code == 204
    assert client.delete("/api/v1/workcells/cell").status_code == 204


def test_request_size_is_bounded(client: TestClient) -> None:
    r = client.put(
        "/api/v1/workcells/big",
        content=b"{" + b" " * (2 << 20) + b"}",
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 413
