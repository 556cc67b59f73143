# ruff: noqa: F811  (pytest fixtures imported from test_service_support)
"""Job endpoints through the TestClient: submit, follow, logs, artifacts, cancel, crash, kill, restart."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

from fastapi.testclient import TestClient

from tests.app.test_service_support import client, job_status, make_client, roots, wait_for  # noqa: F401

J = "/api/v1/jobs"


def test_job_kinds(client: TestClient) -> None:
    kinds = {k["name"]: k for k in client.get("/api/v1/job-kinds").json()}
    assert set(kinds) == {"train", "eval", "selftest"}
    assert {p["name"] for p in kinds["train"]["params"]} >= {"budget_minutes", "device"}
    assert kinds["train"]["workcell"] == "required"


def test_submit_follow_and_download(client: TestClient) -> None:
    r = client.post(
        J, json={"kind": "selftest", "workcell": "cell", "params": {"steps": 5, "step_seconds": 0.01}}
    )
    assert r.status_code == 201, r.text
    job = r.json()
    assert job["status"] in ("queued", "running") and job["params"]["steps"] == 5
    done = wait_for(lambda: job_status(client, job["id"], "succeeded", "failed"))
    assert done["status"] == "succeeded" and done["fraction"] == 1.0
    assert done["metrics"] == {"step": 5.0, "sum": 15.0}
    assert [j["id"] for j in client.get(J, params={"status": "succeeded"}).json()] == [job["id"]]
    assert client.get(J, params={"status": "failed"}).json() == []
    log = client.get(f"{J}/{job['id']}/log").json()
    assert "step 5/5" in log["text"] and log["next_offset"] == log["size"]
    part = client.get(f"{J}/{job['id']}/log", params={"offset": 2, "limit": 5}).json()
    assert part["offset"] == 2 and part["next_offset"] == 7 and part["text"] == log["text"][2:7]
    arts = client.get(f"{J}/{job['id']}/artifacts").json()
    assert arts[0] == {"path": "result.json", "kind": "report", "size": arts[0]["size"], "declared": True}
    got = client.get(f"{J}/{job['id']}/artifacts/result.json")
    assert got.status_code == 200 and json.loads(got.content)["sum"] == 15.0
    assert client.get(f"{J}/{job['id']}/artifacts/nope.txt").status_code == 404
    assert client.get(f"{J}/{job['id']}/artifacts/..%2Fjobs.sqlite").status_code in (404, 422)
    assert client.get(f"{J}/{job['id']}/artifacts/%2E%2E/jobs.sqlite").status_code in (404, 422)
    r = client.delete(f"{J}/{job['id']}")
    assert r.status_code == 409 and "succeeded" in r.json()["detail"]


def test_submit_errors(client: TestClient) -> None:
    def err(body: dict) -> list:
        r = client.post(J, json=body)
        assert r.status_code == 422, r.text
        return r.json()["detail"][0]["loc"]

    assert err({"kind": "nope", "workcell": "cell"}) == ["body", "kind"]
    assert err({"kind": "train"}) == ["body", "workcell"]
    assert err({"kind": "train", "workcell": "missing"}) == ["body", "workcell"]
    assert err({"kind": "train", "workcell": "cell", "budget_minutes": -1})[:2] == ["body", "budget_minutes"]
    assert err({"kind": "train", "workcell": "cell", "device": "tpu"})[:2] == ["body", "device"]
    assert err({"kind": "selftest", "params": {"steps": 0}}) == ["body", "params", "steps"]
    assert err({"kind": "selftest", "params": {"bogus": 1}}) == ["body", "params", "bogus"]
    assert err({"kind": "eval", "workcell": "cell", "params": {"bundle": "../x.pt"}}) == [
        "body",
        "params",
        "bundle",
    ]
    assert err({"kind": "selftest", "extra": 1})[:2] == ["body", "extra"]
    assert client.get(f"{J}/20250101-000000-abcdef").status_code == 404
    assert client.get(f"{J}/nonsense").status_code == 404
    assert client.delete(f"{J}/nonsense").status_code == 404
    assert client.get(f"{J}/nonsense/log").status_code == 404
    assert client.get(f"{J}/nonsense/artifacts").status_code == 404


def test_train_and_eval_requests_parse_as_real_commands(client: TestClient, roots: tuple[Path, Path]) -> None:
    from app.cli import build_parser

    r = client.post(J, json={"kind": "train", "workcell": "cell", "budget_minutes": 3, "device": "cpu"})
    job = r.json()
    assert job["params"] == {
        "budget_minutes": 3.0,
        "device": "cpu",
        "seed": 0,
        "episodes": 1000,
        "smoke": False,
    }
    args = build_parser().parse_args(job["argv"])  # the argv the child gets is a valid `toolaware train`
    assert Path(args.workcell) == (roots[1] / "cell.yaml").resolve()
    assert (args.budget_minutes, args.device, args.seed, args.smoke) == (3.0, "cpu", 0, False)
    client.delete(f"{J}/{job['id']}")
    (roots[0] / "old").mkdir()
    (roots[0] / "old" / "bundle.pt").write_bytes(b"x")
    body = {"kind": "eval", "workcell": "cell", "params": {"bundle": "old/bundle.pt", "episodes": 7}}
    job = client.post(J, json=body).json()
    args = build_parser().parse_args(job["argv"])
    assert Path(args.bundle) == (roots[0] / "old" / "bundle.pt").resolve() and args.episodes == 7
    client.delete(f"{J}/{job['id']}")


def test_crash_kill_cancel_and_queue(client: TestClient) -> None:
    crash = client.post(
        J, json={"kind": "selftest", "params": {"steps": 9, "step_seconds": 0.0, "fail_at": 4}}
    ).json()
    f = wait_for(lambda: job_status(client, crash["id"], "failed", "succeeded"))
    assert f["status"] == "failed" and f["returncode"] == 3
    assert "failing at step 4" in client.get(f"{J}/{crash['id']}/log").json()["text"]  # log kept

    long = client.post(J, json={"kind": "selftest", "params": {"steps": 5000, "step_seconds": 0.05}}).json()
    queued = client.post(J, json={"kind": "selftest", "params": {"steps": 1}}).json()
    run = wait_for(lambda: job_status(client, long["id"], "running"))
    assert client.get(f"{J}/{queued['id']}").json()["status"] == "queued"  # K = 1
    assert client.get("/api/v1/health").json()["jobs_queued"] == 1
    os.kill(run["pid"], signal.SIGKILL)
    dead = wait_for(lambda: job_status(client, long["id"], "failed"))
    assert "SIGKILL" in dead["error"]
    wait_for(lambda: job_status(client, queued["id"], "succeeded"))

    a = client.post(J, json={"kind": "selftest", "params": {"steps": 5000, "step_seconds": 0.05}}).json()
    b = client.post(J, json={"kind": "selftest", "params": {"steps": 1}}).json()
    wait_for(lambda: job_status(client, a["id"], "running"))
    assert client.delete(f"{J}/{b['id']}").json()["status"] == "cancelled"
    assert client.delete(f"{J}/{a['id']}").status_code == 200
    c = wait_for(lambda: job_status(client, a["id"], "cancelled"))
    assert c["error"] == "cancelled on request"


def test_restart_restores_records(roots: tuple[Path, Path]) -> None:
    with make_client(roots) as c:
        ok = c.post(J, json={"kind": "selftest", "params": {"steps": 1}}).json()
        wait_for(lambda: job_status(c, ok["id"], "succeeded"))
        long = c.post(J, json={"kind": "selftest", "params": {"steps": 5000, "step_seconds": 0.05}}).json()
        wait_for(lambda: job_status(c, long["id"], "running"))
    with make_client(roots) as c:  # a new server on the same runs root
        jobs = {j["id"]: j for j in c.get(J).json()}
        assert list(jobs) == [ok["id"], long["id"]]
        assert jobs[ok["id"]]["status"] == "succeeded"
        assert jobs[long["id"]]["status"] == "interrupted"
        assert "step 1/1" in c.get(f"{J}/{ok['id']}/log").json()["text"]


def test_queue_is_bounded(roots: tuple[Path, Path]) -> None:
    with make_client(roots, max_queued_jobs=2) as c:
        long = {"kind": "selftest", "params": {"steps": 5000, "step_seconds": 0.05}}
        first = c.post(J, json=long).json()
        wait_for(lambda: job_status(c, first["id"], "running"))
        assert c.post(J, json=long).status_code == 201
        assert c.post(J, json=long).status_code == 201
        r = c.post(J, json=long)
        assert r.status_code == 429 and "already queued" in r.json()["detail"]


def test_resume_continues_in_the_same_directory(client: TestClient) -> None:
    job = client.post(J, json={"kind": "selftest", "params": {"steps": 5000, "step_seconds": 0.05}}).json()
    wait_for(lambda: job_status(client, job["id"], "running"))
    assert client.post(f"{J}/{job['id']}/resume").status_code == 409  # running
    client.delete(f"{J}/{job['id']}")
    wait_for(lambda: job_status(client, job["id"], "cancelled"))
    r = client.post(f"{J}/{job['id']}/resume")
    assert r.status_code == 200 and r.json()["status"] in ("queued", "running") and r.json()["error"] is None
    run = wait_for(lambda: job_status(client, job["id"], "running"))
    assert run["started_at"] is not None
    log = client.get(f"{J}/{job['id']}/log").json()["text"]
    assert log.count("# toolaware job") == 2  # one log, appended to
    client.delete(f"{J}/{job['id']}")
    assert client.post(f"{J}/nonsense/resume").status_code == 404
    ok = client.post(J, json={"kind": "selftest", "params": {"steps": 1}}).json()
    wait_for(lambda: job_status(client, ok["id"], "succeeded"))
    assert client.post(f"{J}/{ok['id']}/resume").status_code == 409
