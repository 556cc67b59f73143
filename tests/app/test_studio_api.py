"""`toolaware studio` also serves the headless API in the same process, sharing the job manager."""

from __future__ import annotations

import httpx

from app.studio.server import Studio, StudioConfig
from app.studio.util import free_port


def test_studio_serves_the_api_with_its_job_manager(tmp_path) -> None:
    studio = Studio(
        StudioConfig(port=free_port("127.0.0.1"), live=False, runs_dir=tmp_path / "runs", api_port=0)
    )
    try:
        assert studio.api is not None and studio.train is not None
        r = httpx.get(f"{studio.api.url}/api/v1/workcells", timeout=10)
        assert r.status_code == 200
        assert "indy7_paper" in {w["name"] for w in r.json()}
        r = httpx.post(
            f"{studio.api.url}/api/v1/jobs",
            json={
                "kind": "selftest",
                "workcell": "indy7_paper",
                "params": {"steps": 2, "step_seconds": 0.01},
            },
            timeout=10,
        )
        assert r.status_code == 201, r.text
        job_id = r.json()["id"]
        # the job submitted through the API is the studio's own job manager's job
        assert studio.train.manager.get(job_id).id == job_id
        assert studio.train.manager.wait(job_id, timeout=60).status == "succeeded"
    finally:
        studio.close()
