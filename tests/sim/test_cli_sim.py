"""The ``toolaware sim`` and ``toolaware bench control`` entry points, run as subprocesses (bounded)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from toolaware_core.workcell.summary import REPO_ROOT


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=240
    )


def _json(out: str) -> dict:  # type: ignore[type-arg]
    return json.loads(out[out.index("{") :])


@pytest.mark.slow
def test_sim_headless_summary(tmp_path) -> None:  # noqa: ANN001
    rec = tmp_path / "r.npz"
    p = _run("sim", "--scenario", "dynamic_static", "--controller", "ours", "--max-steps", "8",
             "--camera-decimation", "16", "--record", str(rec), "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr
    s = _json(p.stdout)
    assert s["controller"] == "ours" and s["trials"] == 1 and s["mode"] == "lockstep"
    r = s["results"][0]
    assert r["steps"] == 8 and set(r["branch_counts"]) <= {"ik", "rl", "hold"}
    assert {"voxelize_ms", "inference_ms", "total_ms"} <= set(r["timing_p50_ms"])
    assert rec.is_file()


def test_sim_bad_scenario_is_a_clear_error() -> None:
    p = _run("sim", "--scenario", "moon", "--max-steps", "1")
    assert p.returncode == 2 and "allowed" in p.stderr and "dynamic_0.2" in p.stderr


@pytest.mark.slow
def test_bench_control_smoke() -> None:
    p = _run("bench", "control", "--smoke", "--no-cuda", "--json")
    assert p.returncode == 0, p.stderr
    r = _json(p.stdout)
    for stage in ("voxelize_ms", "inference_ms", "ik_ms", "total_ms"):
        st = r["cpu"][stage]
        assert st["p50"] <= st["p99"] <= st["max"] and st["p50"] > 0
    assert r["cuda"] is None and r["gpu_mem_gb"] is None
    assert r["peak_rss_mb"] > 0
    # the IK branch's precision (Engage: the switch reads V_body only); the Protective number depends on
    # the shipped critic, so only its branch counts are checked
    assert r["free_space_tracking_error_engage_mm"] < 0.01 or "rl" in r["free_space_branches_engage"]
    assert sum(r["free_space_branches"].values()) == 100  # one 2 s segment in --smoke
    assert r["cpu"]["points_per_cloud"] > 200_000  # a full 640 x 480 frame
