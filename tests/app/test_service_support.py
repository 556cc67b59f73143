"""Shared fixtures of the service tests: temporary roots, a TestClient, polling helpers."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.service.app import create_app
from app.service.config import ServiceConfig
from app.service.sessions import KinematicBackend
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

TOKEN = "s3cret-token-for-tests"


@pytest.fixture()
def roots(tmp_path: Path) -> tuple[Path, Path]:
    wcs = tmp_path / "workcells"
    wcs.mkdir()
    shutil.copy(DEFAULT_WORKCELL_PATH, wcs / "cell.yaml")
    return tmp_path / "runs", wcs


def make_client(roots: tuple[Path, Path], **cfg: Any) -> TestClient:
    config = ServiceConfig(runs_root=roots[0], workcells_root=roots[1], job_poll_s=0.05, **cfg)
    return TestClient(create_app(config, session_backend=KinematicBackend()))


@pytest.fixture()
def client(roots: tuple[Path, Path]) -> Iterator[TestClient]:
    with make_client(roots, max_sessions=3) as c:
        yield c


def wait_for(fn: Callable[[], Any], timeout: float = 30.0, every: float = 0.02) -> Any:
    """Poll ``fn`` until it returns something truthy; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        v = fn()
        if v:
            return v
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(every)


def job_status(c: TestClient, job_id: str, *statuses: str) -> dict[str, Any] | None:
    j = c.get(f"/api/v1/jobs/{job_id}").json()
    return j if j["status"] in statuses else None
