"""The job manager: runs jobs as child processes, at most K at once, with persistent records.

Each job is ``python -m app <words>`` (words from its :class:`~toolaware_core.jobs.kinds.JobKind`)
in its own process group, stdout and stderr appended to ``runs/<id>/log.txt``. One monitor thread
polls the children, reads the new log lines for the progress protocol
(:mod:`toolaware_core.jobs.progress`), finalizes finished jobs and starts queued ones. The child
writes its log itself, so it never blocks on the server, and its log survives the server.

On start-up, records left ``running`` by a server that stopped or died are marked ``interrupted``;
a child process of such a job that is still alive (verified by its ``TOOLAWARE_JOB_ID``) is
terminated so it does not keep writing into a job the records call finished.
"""

from __future__ import annotations

import builtins
import contextlib
import fcntl
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from toolaware_core.jobs.errors import JobNotFound, JobParamError, JobStateError
from toolaware_core.jobs.kinds import DEFAULT_KINDS, JobContext, JobKind
from toolaware_core.jobs.paths import JOB_ID_RE, inside, workcell_file
from toolaware_core.jobs.process import acquire_runs_lock, proc_has_job, signal_group
from toolaware_core.jobs.progress import JOB_DIR_ENV, JOB_ID_ENV, ArtifactNote, ProgressUpdate, parse_line
from toolaware_core.jobs.store import ACTIVE_STATUSES, FINISHED_STATUSES, JobRecord, JobStore

LOG_NAME = "log.txt"
"""File name of a job's log inside its directory."""
DB_NAME = "jobs.sqlite"
"""File name of the records database inside the runs root."""


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class JobManagerConfig:
    """Where jobs live and how many run at once."""

    runs_root: Path
    """Directory holding ``jobs.sqlite`` and one directory per job (created when missing)."""
    workcells_root: Path
    """Directory of workcell YAML files that jobs may name."""
    max_concurrent: int = 1
    """K: jobs running at once; the rest wait in submission order."""
    poll_s: float = 0.1
    """Monitor period [s]: how often children are polled and logs read."""
    cancel_grace_s: float = 5.0
    """Time between SIGTERM and SIGKILL when a job is cancelled or the manager stops [s]."""
    python: str = sys.executable
    """Interpreter that runs ``-m app``."""
    cwd: Path = field(default_factory=_repo_root)
    """Working directory of the children (the repository root, so ``-m app`` imports)."""

    def __post_init__(self) -> None:
        if not isinstance(self.max_concurrent, int) or not 1 <= self.max_concurrent <= 64:
            raise JobParamError("max_concurrent", self.max_concurrent, "an integer in [1, 64]")
        if not 0.01 <= self.poll_s <= 5.0:
            raise JobParamError("poll_s", self.poll_s, "a number in [0.01, 5] seconds")
        if not 0.0 <= self.cancel_grace_s <= 600.0:
            raise JobParamError("cancel_grace_s", self.cancel_grace_s, "a number in [0, 600] seconds")


@dataclass
class _Running:
    rec: JobRecord
    proc: subprocess.Popen[bytes]
    log_path: Path
    offset: int = 0
    partial: bytes = b""
    kill_at: float | None = None
    cancel_reason: str | None = None


def _new_id() -> str:
    return time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + "-" + secrets.token_hex(3)


class JobManager:
    """Submit, list, follow and cancel jobs.

    Args:
        config: roots and limits.
        kinds: the job kinds offered (default: train, eval, selftest).

    Call :meth:`start` to run the monitor thread and :meth:`stop` to end it (running jobs are then
    terminated and marked interrupted). All methods are thread-safe.
    """

    def __init__(self, config: JobManagerConfig, kinds: dict[str, JobKind] | None = None) -> None:
        self.config = config
        self.kinds = dict(DEFAULT_KINDS if kinds is None else kinds)
        self.runs_root = Path(config.runs_root)
        self.runs_root.mkdir(parents=True, exist_ok=True)
        self._lock_file: IO[str] | None = acquire_runs_lock(self.runs_root)
        self.store = JobStore(self.runs_root / DB_NAME)
        self._lock = threading.RLock()
        self._running: dict[str, _Running] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._listeners: builtins.list[Callable[[JobRecord], None]] = []
        self.recovered: builtins.list[JobRecord] = []
        """Records found ``running`` at start-up (now ``interrupted``)."""
        for rec in self.store.mark_interrupted():
            self.recovered.append(rec)
            if rec.pid and proc_has_job(rec.pid, rec.id):
                signal_group(rec.pid, signal.SIGTERM)

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> JobManager:
        """Start the monitor thread (idempotent); returns self."""
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                self._stop.clear()
                self._thread = threading.Thread(target=self._loop, name="toolaware-jobs", daemon=True)
                self._thread.start()
        return self

    def stop(self, terminate_running: bool = True) -> None:
        """Stop the monitor; terminate running children (SIGTERM, then SIGKILL after the grace time)
        and mark them interrupted. Queued jobs stay queued for the next start."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        with self._lock:
            if terminate_running:
                for rj in self._running.values():
                    signal_group(rj.proc.pid, signal.SIGTERM)
                deadline = time.monotonic() + self.config.cancel_grace_s
                for rj in list(self._running.values()):
                    try:
                        rj.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                    except subprocess.TimeoutExpired:
                        signal_group(rj.proc.pid, signal.SIGKILL)
                        rj.proc.wait(timeout=10)
                    self._read_log(rj)
                    self._set(
                        rj.rec.id,
                        status="interrupted",
                        finished_at=time.time(),
                        returncode=rj.proc.returncode,
                        error="the server stopped while the job was running",
                    )
                self._running.clear()
            self.store.close()
            self._release_lock()

    def _release_lock(self) -> None:
        if self._lock_file is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock_file, fcntl.LOCK_UN)
            self._lock_file.close()
            self._lock_file = None

    def add_listener(self, fn: Callable[[JobRecord], None]) -> None:
        """Call ``fn(record)`` (from the monitor or request thread) after every record change."""
        self._listeners.append(fn)

    # ----------------------------------------------------------------- requests
    def submit(
        self, kind: str, workcell: str | None = None, params: dict[str, Any] | None = None
    ) -> JobRecord:
        """Queue a job; returns its record (status ``queued``).

        Raises:
            JobParamError: unknown kind, bad workcell name or missing file, bad parameter.
        """
        k = self.kinds.get(kind)
        if k is None:
            raise JobParamError("kind", kind, f"one of {sorted(self.kinds)}")
        wc_path: Path | None = None
        if workcell is not None and k.workcell == "none":
            raise JobParamError("workcell", workcell, f"null (kind {kind!r} takes no workcell)")
        if workcell is None and k.workcell == "required":
            raise JobParamError("workcell", None, "the name of a workcell in workcells/")
        if workcell is not None:
            wc_path = workcell_file(Path(self.config.workcells_root), workcell)
            if not wc_path.is_file():
                raise JobParamError("workcell", workcell, f"an existing workcell: {self.workcell_names()}")
        values = k.validate(params)
        job_id = _new_id()
        while (self.runs_root / job_id).exists():
            job_id = _new_id()
        job_dir = self.runs_root / job_id
        ctx = JobContext(job_id=job_id, job_dir=job_dir, workcell_path=wc_path, runs_root=self.runs_root)
        argv = k.build_argv(values, ctx)
        job_dir.mkdir(parents=True)
        rec = JobRecord(
            id=job_id,
            kind=kind,
            workcell=workcell,
            params=values,
            argv=argv,
            status="queued",
            created_at=time.time(),
        )
        self.store.insert(rec)
        self._notify(rec)
        self._wake.set()
        return rec

    def cancel(self, job_id: str) -> JobRecord:
        """Cancel a queued job at once, or terminate a running one (it ends ``cancelled``).

        Raises:
            JobNotFound: unknown id.
            JobStateError: the job already finished.
        """
        with self._lock:
            rec = self.get(job_id)
            if rec.status == "queued":
                return self._set(
                    job_id, status="cancelled", finished_at=time.time(), error="cancelled before it started"
                )
            rj = self._running.get(job_id)
            if rec.status != "running" or rj is None:
                raise JobStateError(
                    f"job {job_id!r} is {rec.status}; only queued or running jobs can be cancelled"
                )
            if rj.cancel_reason is None:
                rj.cancel_reason = "cancelled on request"
                rj.kill_at = time.monotonic() + self.config.cancel_grace_s
                signal_group(rj.proc.pid, signal.SIGTERM)
            self._wake.set()
            return rec

    def resume(self, job_id: str) -> JobRecord:
        """Queue a finished-but-unsuccessful job again, in the same directory with the same command.

        ``toolaware train`` continues from the checkpoints it left there; the log is appended to.

        Raises:
            JobNotFound: unknown id.
            JobStateError: the job is queued, running or succeeded.
        """
        with self._lock:
            rec = self.get(job_id)
            if rec.status not in ("interrupted", "failed", "cancelled"):
                raise JobStateError(
                    f"job {job_id!r} is {rec.status}; only interrupted, failed or cancelled jobs can be resumed"
                )
            new = self._set(
                job_id,
                status="queued",
                started_at=None,
                finished_at=None,
                pid=None,
                returncode=None,
                error=None,
            )
        self._wake.set()
        return new

    def get(self, job_id: str) -> JobRecord:
        """The record of one job (raises :class:`JobNotFound`)."""
        rec = self.store.get(job_id) if isinstance(job_id, str) and JOB_ID_RE.match(job_id) else None
        if rec is None:
            raise JobNotFound(job_id)
        return rec

    def list(self, status: str | None = None) -> builtins.list[JobRecord]:
        """Every record, oldest first (optionally of one status)."""
        return self.store.list(status)

    def wait(self, job_id: str, timeout: float = 60.0) -> JobRecord:
        """Block until the job finished (or the timeout [s] passed); returns its record."""
        deadline = time.monotonic() + timeout
        while True:
            rec = self.get(job_id)
            if rec.status in FINISHED_STATUSES or time.monotonic() > deadline:
                return rec
            time.sleep(min(0.05, self.config.poll_s))

    def job_dir(self, job_id: str) -> Path:
        """Directory of one job (raises :class:`JobNotFound`)."""
        return self.runs_root / self.get(job_id).id

    def read_log(self, job_id: str, offset: int = 0, limit: int = 65536) -> tuple[str, int, int]:
        """Part of a job's log: (text, next offset, total size) [bytes]; text decoded leniently."""
        p = self.job_dir(job_id) / LOG_NAME
        if not p.is_file():
            return "", 0, 0
        size = p.stat().st_size
        offset = max(0, min(int(offset), size))
        with p.open("rb") as f:
            f.seek(offset)
            data = f.read(max(0, int(limit)))
        return data.decode("utf-8", errors="replace"), offset + len(data), size

    def artifacts(self, job_id: str) -> builtins.list[dict[str, Any]]:
        """Files in the job directory: declared artifacts first (with their kind), then the others."""
        rec = self.get(job_id)
        base = (self.runs_root / rec.id).resolve()
        declared = {a["path"]: a["kind"] for a in rec.artifacts}
        out: builtins.list[dict[str, Any]] = []
        files = sorted(p for p in base.rglob("*") if p.is_file() and p.resolve().is_relative_to(base))
        for p in files:
            rel = p.relative_to(base).as_posix()
            kind = declared.get(rel, "log" if rel == LOG_NAME else "file")
            out.append({"path": rel, "kind": kind, "size": p.stat().st_size, "declared": rel in declared})
        out.sort(key=lambda a: (not a["declared"], a["path"]))
        return out

    def artifact_path(self, job_id: str, rel: str) -> Path:
        """The file ``rel`` of a job.

        Raises:
            JobParamError: the path leaves the job directory.
            FileNotFoundError: no such file in it.
        """
        base = self.job_dir(job_id)
        p = inside(base, rel, "path")
        if not p.is_file():
            raise FileNotFoundError(f"job {job_id!r} has no file {rel!r}; see its artifacts list")
        return p

    def workcell_names(self) -> builtins.list[str]:
        """Stems of the YAML files in the workcells root."""
        return sorted(p.stem for p in Path(self.config.workcells_root).glob("*.yaml"))

    def workcell_in_use(self, name: str) -> builtins.list[str]:
        """Ids of queued or running jobs that use workcell ``name``."""
        return [r.id for r in self.store.list() if r.workcell == name and r.status in ACTIVE_STATUSES]

    def running_count(self) -> int:
        """Number of child processes running now."""
        with self._lock:
            return len(self._running)

    # ----------------------------------------------------------------- monitor
    def _notify(self, rec: JobRecord) -> None:
        for fn in list(self._listeners):
            with contextlib.suppress(Exception):
                fn(rec)

    def _set(self, job_id: str, **changes: Any) -> JobRecord:
        rec = self.store.update(job_id, **changes)
        self._notify(rec)
        return rec

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception as e:  # keep the monitor alive; the error goes to stderr
                print(f"toolaware jobs: monitor error: {e!r}", file=sys.stderr)
            self._wake.wait(self.config.poll_s)
            self._wake.clear()

    def tick(self) -> None:
        """One monitor step: read logs, finalize finished children, start queued jobs."""
        with self._lock:
            now = time.monotonic()
            for job_id, rj in list(self._running.items()):
                self._read_log(rj)
                rc = rj.proc.poll()
                if rc is None:
                    if rj.kill_at is not None and now > rj.kill_at:
                        signal_group(rj.proc.pid, signal.SIGKILL)
                        rj.kill_at = None
                    continue
                self._read_log(rj)
                self._finalize(rj, rc)
                del self._running[job_id]
            if self._stop.is_set():
                return
            free = self.config.max_concurrent - len(self._running)
            if free > 0:
                for rec in self.store.list("queued")[:free]:
                    self._launch(rec)

    def _launch(self, rec: JobRecord) -> None:
        job_dir = self.runs_root / rec.id
        job_dir.mkdir(parents=True, exist_ok=True)
        log_path = job_dir / LOG_NAME
        env = dict(os.environ)
        env[JOB_ID_ENV] = rec.id
        env[JOB_DIR_ENV] = str(job_dir.resolve())
        env["PYTHONUNBUFFERED"] = "1"
        kind = self.kinds.get(rec.kind)
        module = kind.module if kind is not None else "app"
        cmd = [self.config.python, "-m", module, *rec.argv]
        log: IO[bytes]
        with log_path.open("ab") as log:
            shown = "toolaware" if module == "app" else f"python -m {module}"
            log.write(f"# toolaware job {rec.id} ({rec.kind}): {shown} {' '.join(rec.argv)}\n".encode())
            log.flush()
            try:
                proc = subprocess.Popen(
                    cmd,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    cwd=str(self.config.cwd),
                    env=env,
                    start_new_session=True,
                )
            except OSError as e:
                log.write(f"# could not start: {e}\n".encode())
                self._set(rec.id, status="failed", finished_at=time.time(), error=f"could not start: {e}")
                return
        new = self._set(rec.id, status="running", started_at=time.time(), pid=proc.pid)
        self._running[rec.id] = _Running(
            rec=new, proc=proc, log_path=log_path, offset=log_path.stat().st_size
        )

    def _read_log(self, rj: _Running) -> None:
        try:
            with rj.log_path.open("rb") as f:
                f.seek(rj.offset)
                data = f.read(1 << 20)
        except OSError:
            return
        if not data:
            return
        rj.offset += len(data)
        buf = rj.partial + data
        *lines, rj.partial = buf.split(b"\n")
        if len(rj.partial) > 1 << 16:  # a runaway line without newline: drop it
            rj.partial = b""
        changes: dict[str, Any] = {}
        metrics = dict(rj.rec.metrics)
        artifacts = list(rj.rec.artifacts)
        for raw in lines:
            msg = parse_line(raw.decode("utf-8", errors="replace"))
            if isinstance(msg, ProgressUpdate):
                changes["fraction"] = msg.fraction
                changes["eta_s"] = msg.eta_s
                if msg.message is not None:
                    changes["message"] = msg.message
                if msg.metrics:
                    metrics.update(msg.metrics)
                    changes["metrics"] = metrics
            elif isinstance(msg, ArtifactNote):
                rel = self._artifact_rel(rj.rec.id, msg.path)
                if rel is not None and all(a["path"] != rel for a in artifacts):
                    artifacts.append({"path": rel, "kind": msg.kind})
                    changes["artifacts"] = artifacts
        if changes:
            rj.rec = self._set(rj.rec.id, **changes)

    def _artifact_rel(self, job_id: str, path: str) -> str | None:
        base = (self.runs_root / job_id).resolve()
        p = Path(path)
        p = (p if p.is_absolute() else base / p).resolve()
        return p.relative_to(base).as_posix() if p.is_relative_to(base) and p != base else None

    def _finalize(self, rj: _Running, rc: int) -> None:
        now = time.time()
        if rj.cancel_reason is not None:
            self._set(rj.rec.id, status="cancelled", finished_at=now, returncode=rc, error=rj.cancel_reason)
        elif rc == 0:
            self._set(rj.rec.id, status="succeeded", finished_at=now, returncode=0, fraction=1.0, eta_s=0.0)
        else:
            if rc < 0:
                try:
                    name = signal.Signals(-rc).name
                except ValueError:
                    name = f"signal {-rc}"
                why = f"killed by {name}"
            else:
                why = f"exited with status {rc}"
            self._set(
                rj.rec.id,
                status="failed",
                finished_at=now,
                returncode=rc,
                error=f"{why}; see the log ({LOG_NAME})",
            )
