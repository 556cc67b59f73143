"""The assembled studio (no browser): tabs built, loopback URL, a bad workcell fails before binding,
and ``toolaware studio --max-seconds`` exits by itself."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from app.studio.server import Studio, StudioConfig
from app.studio.util import free_port
from toolaware_core.errors import WorkcellError

REPO = Path(__file__).resolve().parents[2]


def test_studio_builds_and_closes(tmp_path: Path) -> None:
    port = free_port()
    studio = Studio(StudioConfig(port=port, runs_dir=tmp_path / "runs"))
    try:
        assert studio.url == f"http://127.0.0.1:{port}"
        assert studio.live is not None and studio.train is not None
        assert "rev 0" in studio.status.content
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass  # it listens
    finally:
        studio.close()
    studio.close()  # idempotent


def test_bad_workcell_fails_before_binding(tmp_path: Path) -> None:
    port = free_port()
    with pytest.raises(WorkcellError):
        Studio(StudioConfig(workcell=tmp_path / "missing.yaml", port=port))
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # still free: nothing was started


@pytest.mark.slow
def test_pixel_ratio_goes_into_the_url_and_a_bad_one_is_refused_before_binding() -> None:
    from app.studio.server import studio_url
    from toolaware_core.errors import ToolawareError

    assert studio_url("127.0.0.1", 8080) == "http://127.0.0.1:8080"
    assert studio_url("127.0.0.1", 8080, 0.5) == "http://127.0.0.1:8080/?fixedDpr=0.5"
    port = free_port()
    for bad in (0.0, -1.0, float("nan"), 10.0):
        with pytest.raises(ToolawareError, match="pixel_ratio"):
            Studio(StudioConfig(port=port, pixel_ratio=bad))
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # still free: nothing was started


def test_studio_command_is_bounded() -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "app",
            "studio",
            "--port",
            "0",
            "--no-live",
            "--no-train",
            "--max-seconds",
            "1",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert out.returncode == 0, out.stderr
    assert "Toolaware Studio: http://127.0.0.1:" in out.stdout
