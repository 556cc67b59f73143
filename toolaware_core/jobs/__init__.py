"""Jobs: training and evaluation runs as child processes, with persistent records under ``runs/``."""

from toolaware_core.jobs.progress import (
    ARTIFACT_PREFIX,
    JOB_DIR_ENV,
    JOB_ID_ENV,
    PROGRESS_PREFIX,
    ArtifactNote,
    ProgressUpdate,
    emit_artifact,
    emit_progress,
    job_dir,
    parse_line,
)

__all__ = [
    "ARTIFACT_PREFIX",
    "JOB_DIR_ENV",
    "JOB_ID_ENV",
    "PROGRESS_PREFIX",
    "ArtifactNote",
    "ProgressUpdate",
    "emit_artifact",
    "emit_progress",
    "job_dir",
    "parse_line",
]
