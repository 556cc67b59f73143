"""Persistent job records: one SQLite database (``runs/jobs.sqlite``) in WAL mode.

Every change is one short transaction, so a ``kill -9`` of the server at any moment leaves the
database consistent (SQLite's journal guarantees it; WAL keeps readers and the writer apart).
Logs and artifacts are plain files under ``runs/<job id>/``; the database holds the records only.
"""

from __future__ import annotations

import builtins
import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled", "interrupted"]
"""Life of a job: queued -> running -> succeeded | failed | cancelled; running -> interrupted when
the server stopped (or died) while the job ran; queued -> cancelled."""
JOB_STATUSES: tuple[str, ...] = ("queued", "running", "succeeded", "failed", "cancelled", "interrupted")
FINISHED_STATUSES: frozenset[str] = frozenset({"succeeded", "failed", "cancelled", "interrupted"})
ACTIVE_STATUSES: frozenset[str] = frozenset({"queued", "running"})

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT UNIQUE NOT NULL,
    kind TEXT NOT NULL,
    workcell TEXT,
    params TEXT NOT NULL,
    argv TEXT NOT NULL,
    status TEXT NOT NULL,
    created_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    pid INTEGER,
    returncode INTEGER,
    fraction REAL NOT NULL DEFAULT 0,
    eta_s REAL,
    message TEXT,
    metrics TEXT NOT NULL DEFAULT '{}',
    artifacts TEXT NOT NULL DEFAULT '[]',
    error TEXT
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status);
"""


@dataclass(frozen=True)
class JobRecord:
    """One job as stored (an immutable snapshot)."""

    id: str
    """Job id, also the name of its directory under the runs root."""
    kind: str
    """Job kind (a key of the kind registry: ``train``, ``eval``, ``selftest``)."""
    workcell: str | None
    """Name of the workcell it uses (file stem under ``workcells/``), if any."""
    params: dict[str, Any]
    """Validated parameters the job was submitted with."""
    argv: list[str]
    """Arguments after ``python -m <module of the kind>`` (for ``app``: the ``toolaware`` words)."""
    status: str
    """One of :data:`JOB_STATUSES`."""
    created_at: float
    """Submission time [s since the epoch]."""
    started_at: float | None = None
    """Time the child process started [s since the epoch]."""
    finished_at: float | None = None
    """Time it ended [s since the epoch]."""
    pid: int | None = None
    """Process id of the child while it runs (kept afterwards for the record)."""
    returncode: int | None = None
    """Exit status (negative: killed by that signal)."""
    fraction: float = 0.0
    """Progress in [0, 1] from the job's last ``PROGRESS`` line."""
    eta_s: float | None = None
    """Seconds left, as the job last estimated."""
    message: str | None = None
    """Last phase text of the job."""
    metrics: dict[str, float] = field(default_factory=dict)
    """Latest metric values reported by the job."""
    artifacts: list[dict[str, str]] = field(default_factory=list)
    """Files the job declared (``{"path", "kind"}``, paths relative to the job directory)."""
    error: str | None = None
    """Why it failed, was cancelled or interrupted."""


_JSON_COLS = ("params", "argv", "metrics", "artifacts")


def _row_to_record(row: sqlite3.Row) -> JobRecord:
    d = {k: row[k] for k in row.keys() if k != "seq"}
    for k in _JSON_COLS:
        d[k] = json.loads(d[k])
    return JobRecord(**d)


class JobStore:
    """Thread-safe access to the job records database.

    Args:
        path: the SQLite file (created with its parent directory when missing).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None, timeout=10)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)

    def close(self) -> None:
        """Close the connection (the records stay on disk)."""
        with self._lock:
            self._db.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")

    def insert(self, rec: JobRecord) -> JobRecord:
        """Store a new record (its id must be unused)."""
        d = {k: getattr(rec, k) for k in JobRecord.__dataclass_fields__}
        for k in _JSON_COLS:
            d[k] = json.dumps(d[k])
        cols = ", ".join(d)
        marks = ", ".join(f":{k}" for k in d)
        with self._tx() as db:
            db.execute(f"INSERT INTO jobs ({cols}) VALUES ({marks})", d)
        return rec

    def update(self, job_id: str, **changes: Any) -> JobRecord:
        """Change some fields of one record in one transaction; returns the new record.

        Raises:
            KeyError: no job has that id.
        """
        bad = set(changes) - set(JobRecord.__dataclass_fields__) - {"id"}
        if bad or "id" in changes:
            raise ValueError(f"cannot update fields {sorted(bad | ({'id'} & set(changes)))}")
        vals = {k: (json.dumps(v) if k in _JSON_COLS else v) for k, v in changes.items()}
        with self._tx() as db:
            if vals:
                sets = ", ".join(f"{k} = :{k}" for k in vals)
                cur = db.execute(f"UPDATE jobs SET {sets} WHERE id = :_id", {**vals, "_id": job_id})
                if cur.rowcount == 0:
                    raise KeyError(job_id)
            row = db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            raise KeyError(job_id)
        return _row_to_record(row)

    def get(self, job_id: str) -> JobRecord | None:
        """The record of one job, or None."""
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return None if row is None else _row_to_record(row)

    def list(self, status: str | None = None, limit: int = 1000) -> builtins.list[JobRecord]:
        """Records in submission order (oldest first), optionally of one status."""
        with self._lock:
            if status is None:
                rows = self._db.execute("SELECT * FROM jobs ORDER BY seq LIMIT ?", (limit,)).fetchall()
            else:
                rows = self._db.execute(
                    "SELECT * FROM jobs WHERE status = ? ORDER BY seq LIMIT ?", (status, limit)
                ).fetchall()
        return [_row_to_record(r) for r in rows]

    def mark_interrupted(self, now: float | None = None) -> builtins.list[JobRecord]:
        """Mark every ``running`` record ``interrupted`` (called when a manager starts).

        Returns the records as they were before the change (their pids tell which processes may
        still be alive).
        """
        t = time.time() if now is None else now
        with self._tx() as db:
            rows = db.execute("SELECT * FROM jobs WHERE status = 'running'").fetchall()
            db.execute(
                "UPDATE jobs SET status = 'interrupted', finished_at = ?, "
                "error = 'the server stopped while the job was running' WHERE status = 'running'",
                (t,),
            )
        return [_row_to_record(r) for r in rows]

    def integrity_ok(self) -> bool:
        """True when ``PRAGMA integrity_check`` reports ``ok``."""
        with self._lock:
            return self._db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
