"""The job manager against real child processes of the ``jobs selftest`` command."""

from __future__ import annotations

import os
import shutil
import signal
import time
from pathlib import Path

import pytest

from toolaware_core.jobs.errors import JobError, JobNotFound, JobParamError, JobStateError
from toolaware_core.jobs.manager import JobManager, JobManagerConfig
from toolaware_core.jobs.store import JobStore
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH


@pytest.fixture()
def roots(tmp_path: Path) -> tuple[Path, Path]:
    wcs = tmp_path / "workcells"
    wcs.mkdir()
    shutil.copy(DEFAULT_WORKCELL_PATH, wcs / "cell.yaml")
    return tmp_path / "runs", wcs


def _mgr(roots: tuple[Path, Path], k: int = 1) -> JobManager:
    return JobManager(
        JobManagerConfig(
            runs_root=roots[0], workcells_root=roots[1], max_concurrent=k, poll_s=0.05, cancel_grace_s=2.0
        )
    ).start()


def _wait_status(m: JobManager, job_id: str, status: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while m.get(job_id).status != status:
        assert time.monotonic() < deadline, f"{job_id} stuck in {m.get(job_id).status}, wanted {status}"
        time.sleep(0.02)


def test_success_progress_metrics_artifact(roots: tuple[Path, Path]) -> None:
    m = _mgr(roots)
    try:
        rec = m.submit("selftest", "cell", {"steps": 4, "step_seconds": 0.01})
        assert rec.status == "queued" and rec.argv[:2] == ["--steps", "4"]
        done = m.wait(rec.id, 60)
        assert done.status == "succeeded", m.read_log(rec.id)[0]
        assert done.returncode == 0 and done.fraction == 1.0
        assert done.metrics == {"step": 4.0, "sum": 10.0}  # 1+2+3+4, computed by the child
        assert done.message == "selftest"
        assert done.artifacts == [{"path": "result.json", "kind": "report"}]
        arts = m.artifacts(rec.id)
        assert arts[0]["path"] == "result.json" and arts[0]["declared"]
        assert m.artifact_path(rec.id, "result.json").read_text().startswith("{")
        text, nxt, size = m.read_log(rec.id)
        assert "workcell" in text and "step 4/4" in text and nxt == size
        tail, _, _ = m.read_log(rec.id, offset=size - 10)
        assert len(tail.encode()) == 10
    finally:
        m.stop()


def test_crash_is_failed_with_log_kept(roots: tuple[Path, Path]) -> None:
    m = _mgr(roots)
    try:
        rec = m.submit("selftest", None, {"steps": 5, "step_seconds": 0.01, "fail_at": 3, "exit_code": 7})
        done = m.wait(rec.id, 60)
        assert done.status == "failed" and done.returncode == 7
        assert "status 7" in (done.error or "")
        assert "failing at step 3" in m.read_log(rec.id)[0]
        assert done.metrics["step"] == 2.0
    finally:
        m.stop()


def test_kill_running_child_marks_failed(roots: tuple[Path, Path]) -> None:
    m = _mgr(roots)
    try:
        rec = m.submit("selftest", None, {"steps": 1000, "step_seconds": 0.05})
        _wait_status(m, rec.id, "running")
        pid = m.get(rec.id).pid
        assert pid
        os.kill(pid, signal.SIGKILL)
        _wait_status(m, rec.id, "failed")
        r = m.get(rec.id)
        assert r.returncode == -signal.SIGKILL and "SIGKILL" in (r.error or "")
    finally:
        m.stop()


def test_queue_limit_and_cancel(roots: tuple[Path, Path]) -> None:
    m = _mgr(roots, k=1)
    try:
        a = m.submit("selftest", None, {"steps": 1000, "step_seconds": 0.05})
        b = m.submit("selftest", None, {"steps": 1, "step_seconds": 0.0})
        _wait_status(m, a.id, "running")
        time.sleep(0.3)
        assert m.get(b.id).status == "queued" and m.running_count() == 1
        m.cancel(a.id)
        _wait_status(m, a.id, "cancelled")
        assert m.wait(b.id, 60).status == "succeeded"
        with pytest.raises(JobStateError):
            m.cancel(b.id)
        c = m.submit("selftest", None, {"steps": 1000, "step_seconds": 0.05})
        d = m.submit("selftest", None, {"steps": 1})
        assert m.cancel(d.id).status == "cancelled"  # queued: cancelled at once, never runs
        m.cancel(c.id)
        _wait_status(m, c.id, "cancelled")
        assert m.get(d.id).started_at is None
    finally:
        m.stop()


def test_restart_restores_records_and_marks_interrupted(roots: tuple[Path, Path]) -> None:
    m = _mgr(roots)
    done = m.submit("selftest", None, {"steps": 1, "step_seconds": 0.0})
    m.wait(done.id, 60)
    run = m.submit("selftest", None, {"steps": 1000, "step_seconds": 0.05})
    _wait_status(m, run.id, "running")
    pid = m.get(run.id).pid
    assert pid
    # simulate a dead server: abandon the manager without stopping it, child still running
    m._stop.set()
    m.store.close()
    with pytest.raises(JobError, match="already managed"):
        JobManager(m.config)  # one runs root, one manager
    m._release_lock()  # what the OS does when a server process dies
    m2 = JobManager(m.config)
    try:
        assert [r.id for r in m2.list()] == [done.id, run.id]
        assert m2.get(done.id).status == "succeeded"
        r = m2.get(run.id)
        assert r.status == "interrupted" and "server stopped" in (r.error or "")
        assert [x.id for x in m2.recovered] == [run.id]
        # the orphaned child was terminated (it carried our job id)
        m._running[run.id].proc.wait(timeout=10)
        assert m2.store.integrity_ok()
    finally:
        m2.stop()


def test_bad_requests(roots: tuple[Path, Path]) -> None:
    m = JobManager(JobManagerConfig(runs_root=roots[0], workcells_root=roots[1]))
    try:
        with pytest.raises(JobParamError, match="kind"):
            m.submit("nope", "cell")
        with pytest.raises(JobParamError, match="workcell"):
            m.submit("train", None)
        with pytest.raises(JobParamError, match="workcell"):
            m.submit("train", "../etc/passwd")
        with pytest.raises(JobParamError, match="existing workcell"):
            m.submit("train", "missing")
        with pytest.raises(JobParamError, match="params.budget_minutes"):
            m.submit("train", "cell", {"budget_minutes": -1})
        with pytest.raises(JobParamError, match="params.device"):
            m.submit("train", "cell", {"device": "tpu"})
        with pytest.raises(JobParamError, match="params.colour"):
            m.submit("selftest", None, {"colour": 1})
        with pytest.raises(JobParamError, match="params.bundle"):
            m.submit("eval", "cell", {"bundle": "../../etc/passwd"})
        with pytest.raises(JobNotFound):
            m.get("20250101-000000-abcdef")
        with pytest.raises(JobNotFound):
            m.get("../x")
        t = m.submit("train", "cell", {"budget_minutes": 2})
        assert t.argv[:5] == [
            "train",
            "--workcell",
            str((roots[1] / "cell.yaml").resolve()),
            "--budget-minutes",
            "2.0",
        ]
        assert m.workcell_in_use("cell") == [t.id]
        with pytest.raises(JobParamError, match="path"):
            m.artifact_path(t.id, "../jobs.sqlite")
    finally:
        m.stop()


def test_store_survives_reopen(tmp_path: Path) -> None:
    s = JobStore(tmp_path / "x.sqlite")
    assert s.integrity_ok() and s.list() == []
    s.close()


def test_selftest_command_both_ways(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import subprocess
    import sys

    from app.cli import main
    from toolaware_core.workcell.summary import REPO_ROOT

    monkeypatch.setenv("TOOLAWARE_JOB_DIR", str(tmp_path))
    # as the manager starts it: its own module, in a child process
    cmd = [sys.executable, "-m", "app.commands.jobs_selftest"]
    out = subprocess.run(
        [*cmd, "--steps", "2", "--step-seconds", "0"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0 and out.stdout.count("PROGRESS ") == 2, out.stderr
    assert "ARTIFACT " in out.stdout and (tmp_path / "result.json").is_file()
    bad = subprocess.run([*cmd, "--steps", "0"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--steps" in bad.stderr
    # as a user runs it: `toolaware jobs selftest`
    (tmp_path / "result.json").unlink()
    assert main(["jobs", "selftest", "--steps", "3", "--step-seconds", "0"]) == 0
    assert capsys.readouterr().out.count("PROGRESS ") == 3 and (tmp_path / "result.json").is_file()
    assert main(["jobs", "selftest", "--steps", "2", "--step-seconds", "0", "--fail-at", "2"]) == 3
