"""Process-level helpers of the job manager: the runs-root lock, process groups, orphan checks."""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path
from typing import IO

from toolaware_core.jobs.errors import JobError
from toolaware_core.jobs.progress import JOB_ID_ENV

LOCK_NAME = "jobs.lock"
"""Lock file that makes one manager the owner of a runs root."""


def proc_has_job(pid: int, job_id: str) -> bool:
    """True when process ``pid`` exists and carries ``TOOLAWARE_JOB_ID=job_id`` (Linux /proc)."""
    try:
        env = Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return False
    return f"{JOB_ID_ENV}={job_id}".encode() in env.split(b"\x00")


def acquire_runs_lock(root: Path) -> IO[str]:
    """Hold ``runs/jobs.lock`` for the manager's lifetime, so one runs root has one manager.

    The OS releases the lock when the process dies (even by SIGKILL), so a crash never leaves a
    stale lock behind.
    """
    f = (root / LOCK_NAME).open("a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.seek(0)
        holder = f.read().strip() or "?"
        f.close()
        raise JobError(
            f"runs root {str(root)!r} is already managed by another job manager (pid {holder}); share that"
            " JobManager (e.g. start_service_in_thread(..., jobs=manager)) or use another runs root"
        ) from None
    f.seek(0)
    f.truncate()
    f.write(str(os.getpid()))
    f.flush()
    return f


def signal_group(pid: int, sig: int) -> None:
    """Send ``sig`` to the process group led by ``pid`` (each job runs in its own); gone is fine."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, sig)
