"""The line protocol by which a job tells the job manager how far it is.

A job is any ``toolaware`` command run as a child process. Its stdout and stderr go to
``runs/<job id>/log.txt``. Lines that start with one of these words (then one space, then one JSON
object on the same line) are parsed by the manager; every other line is just log text::

    PROGRESS {"fraction": 0.25, "eta_s": 310.0, "metrics": {"loss": 0.12}, "message": "perception"}
    ARTIFACT {"path": "bundle.pt", "kind": "bundle"}

``PROGRESS`` fields (all optional except ``fraction``):
    fraction: float in [0, 1], how much of the job is done.
    eta_s: float >= 0, estimated seconds left.
    metrics: flat object of name -> number (latest values; later lines overwrite earlier keys).
    message: short human-readable phase text.

``ARTIFACT`` fields:
    path: file the job wrote, relative to its job directory (``$TOOLAWARE_JOB_DIR``) or absolute
        inside it; files outside the job directory are not served.
    kind: free word, e.g. ``bundle``, ``report``, ``plot``.

The manager gives every job the environment variables ``TOOLAWARE_JOB_ID`` and
``TOOLAWARE_JOB_DIR`` (an existing, empty directory that is the job's to write in). A command that
is not run by the manager sees neither, and :func:`emit_progress` still prints (harmless text).
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

PROGRESS_PREFIX = "PROGRESS "
"""Start of a progress line (note the space)."""
ARTIFACT_PREFIX = "ARTIFACT "
"""Start of an artifact line (note the space)."""
JOB_ID_ENV = "TOOLAWARE_JOB_ID"
"""Environment variable holding the job id in a managed child process."""
JOB_DIR_ENV = "TOOLAWARE_JOB_DIR"
"""Environment variable holding the job's own directory in a managed child process."""


@dataclass(frozen=True)
class ProgressUpdate:
    """One parsed ``PROGRESS`` line."""

    fraction: float
    """Fraction done, clipped to [0, 1]."""
    eta_s: float | None = None
    """Estimated seconds left, or None when the job did not say."""
    metrics: dict[str, float] = field(default_factory=dict)
    """Latest metric values named by the job."""
    message: str | None = None
    """Short phase text, or None."""


@dataclass(frozen=True)
class ArtifactNote:
    """One parsed ``ARTIFACT`` line."""

    path: str
    """Path as the job wrote it (relative to its job directory, or absolute)."""
    kind: str = "file"
    """Free word naming what the file is (bundle, report, plot, ...)."""


def _finite(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def parse_line(line: str) -> ProgressUpdate | ArtifactNote | None:
    """Parse one log line; returns None for ordinary text or a malformed protocol line.

    Malformed lines are never an error: a job's log may contain anything.
    """
    line = line.rstrip("\r\n")
    if line.startswith(PROGRESS_PREFIX):
        try:
            obj = json.loads(line[len(PROGRESS_PREFIX) :])
        except (ValueError, RecursionError):
            return None
        if not isinstance(obj, dict):
            return None
        frac = _finite(obj.get("fraction"))
        if frac is None:
            return None
        eta = _finite(obj.get("eta_s"))
        raw = obj.get("metrics")
        metrics: dict[str, float] = {}
        if isinstance(raw, dict):
            for k, v in raw.items():
                fv = _finite(v)
                if fv is not None:
                    metrics[str(k)[:64]] = fv
        msg = obj.get("message")
        return ProgressUpdate(
            fraction=min(1.0, max(0.0, frac)),
            eta_s=None if eta is None else max(0.0, eta),
            metrics=metrics,
            message=str(msg)[:200] if msg is not None else None,
        )
    if line.startswith(ARTIFACT_PREFIX):
        try:
            obj = json.loads(line[len(ARTIFACT_PREFIX) :])
        except (ValueError, RecursionError):
            return None
        if not isinstance(obj, dict) or not isinstance(obj.get("path"), str) or not obj["path"]:
            return None
        return ArtifactNote(path=obj["path"], kind=str(obj.get("kind", "file"))[:32])
    return None


def emit_progress(
    fraction: float,
    *,
    eta_s: float | None = None,
    metrics: dict[str, float] | None = None,
    message: str | None = None,
    file: TextIO | None = None,
) -> None:
    """Print one ``PROGRESS`` line and flush (call it from a job command).

    Args:
        fraction: how much is done, in [0, 1].
        eta_s: estimated seconds left [s], if known.
        metrics: name -> number, e.g. ``{"loss": 0.1, "cost_rate": 0.02}``.
        message: short phase text.
        file: stream to print to (default stdout).
    """
    obj: dict[str, Any] = {"fraction": float(fraction)}
    if eta_s is not None:
        obj["eta_s"] = float(eta_s)
    if metrics:
        obj["metrics"] = {str(k): float(v) for k, v in metrics.items()}
    if message is not None:
        obj["message"] = message
    out = file or sys.stdout
    out.write(PROGRESS_PREFIX + json.dumps(obj, allow_nan=False) + "\n")
    out.flush()


def emit_artifact(path: str | Path, kind: str = "file", *, file: TextIO | None = None) -> None:
    """Print one ``ARTIFACT`` line and flush (the file should already be written)."""
    out = file or sys.stdout
    out.write(ARTIFACT_PREFIX + json.dumps({"path": str(path), "kind": kind}) + "\n")
    out.flush()


def job_dir() -> Path | None:
    """The directory the job manager gave this process (``$TOOLAWARE_JOB_DIR``), or None."""
    d = os.environ.get(JOB_DIR_ENV)
    return Path(d) if d else None
