"""``/api/v1/jobs``: submit train / eval jobs, follow them, cancel them, download artifacts."""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Query
from fastapi.responses import FileResponse

from app.service.auth import require_token
from app.service.context import Ctx
from app.service.schemas import Artifact, Job, JobCreate, JobKindInfo, JobLog, errors
from toolaware_core.jobs.store import JobRecord

router = APIRouter(prefix="/api/v1", tags=["jobs"])
JobStatusQ = Literal["queued", "running", "succeeded", "failed", "cancelled", "interrupted"]


def _job(rec: JobRecord) -> dict[str, Any]:
    return dataclasses.asdict(rec)


@router.get("/job-kinds", response_model=list[JobKindInfo], summary="Job kinds and their parameters")
def job_kinds(ctx: Ctx) -> list[dict[str, Any]]:
    """Every kind a POST /jobs may name, with each parameter's type, default and allowed values."""
    return [
        {
            "name": k.name,
            "description": k.description,
            "workcell": k.workcell,
            "params": [
                {"name": p.name, "type": p.type, "default": p.default, "doc": p.doc, "allowed": p.allowed()}
                for p in k.params
            ],
        }
        for k in ctx.jobs.kinds.values()
    ]


@router.post(
    "/jobs",
    status_code=201,
    response_model=Job,
    summary="Submit a job",
    dependencies=[Depends(require_token)],
    responses=errors(400, 401, 413, 422, 429),
)
def create_job(body: JobCreate, ctx: Ctx) -> dict[str, Any]:
    """Queue a job; it starts as soon as fewer than K jobs run. Returns the record (``queued``)."""
    if len(ctx.jobs.list("queued")) >= ctx.config.max_queued_jobs:
        raise HTTPException(429, f"{ctx.config.max_queued_jobs} jobs are already queued; wait or cancel some")
    params: dict[str, Any] = dict(body.params)
    if body.budget_minutes is not None:
        params["budget_minutes"] = body.budget_minutes
    if body.device is not None:
        params["device"] = body.device
    return _job(ctx.jobs.submit(body.kind, body.workcell, params))


@router.get("/jobs", response_model=list[Job], summary="List jobs", responses=errors(422))
def list_jobs(
    ctx: Ctx,
    status: Annotated[JobStatusQ | None, Query(description="only jobs in this state")] = None,
) -> list[dict[str, Any]]:
    """Every job record, oldest first."""
    return [_job(r) for r in ctx.jobs.list(status)]


@router.get(
    "/jobs/{job_id}", response_model=Job, summary="Status, progress and metrics", responses=errors(404)
)
def get_job(job_id: str, ctx: Ctx) -> dict[str, Any]:
    """One job record: status, progress fraction, ETA, latest metrics, declared artifacts."""
    return _job(ctx.jobs.get(job_id))


@router.delete(
    "/jobs/{job_id}",
    response_model=Job,
    summary="Cancel a job",
    dependencies=[Depends(require_token)],
    responses=errors(401, 404, 409),
)
def cancel_job(job_id: str, ctx: Ctx) -> dict[str, Any]:
    """A queued job is cancelled at once; a running one is terminated (SIGTERM, then SIGKILL)."""
    return _job(ctx.jobs.cancel(job_id))


@router.post(
    "/jobs/{job_id}/resume",
    response_model=Job,
    summary="Resume a job",
    dependencies=[Depends(require_token)],
    responses=errors(401, 404, 409, 429),
)
def resume_job(job_id: str, ctx: Ctx) -> dict[str, Any]:
    """Queue an interrupted, failed or cancelled job again in its own directory (training resumes
    from its checkpoints; the log is appended to)."""
    if len(ctx.jobs.list("queued")) >= ctx.config.max_queued_jobs:
        raise HTTPException(429, f"{ctx.config.max_queued_jobs} jobs are already queued; wait or cancel some")
    return _job(ctx.jobs.resume(job_id))


@router.get("/jobs/{job_id}/log", response_model=JobLog, summary="Read the log", responses=errors(404, 422))
def get_log(
    job_id: str,
    ctx: Ctx,
    offset: Annotated[int, Query(ge=0, le=2**40, description="byte offset to start at")] = 0,
    limit: Annotated[int, Query(ge=1, le=1 << 20, description="at most this many bytes")] = 65536,
) -> dict[str, Any]:
    """A slice of ``runs/<id>/log.txt``; poll with ``offset=next_offset`` to follow it."""
    text, nxt, size = ctx.jobs.read_log(job_id, offset, limit)
    return {"text": text, "offset": min(offset, size), "next_offset": nxt, "size": size}


@router.get(
    "/jobs/{job_id}/artifacts", response_model=list[Artifact], summary="List artifacts", responses=errors(404)
)
def list_artifacts(job_id: str, ctx: Ctx) -> list[dict[str, Any]]:
    """Files in the job's directory (declared artifacts first: bundles, reports, plots)."""
    return ctx.jobs.artifacts(job_id)


@router.get(
    "/jobs/{job_id}/artifacts/{path:path}",
    response_class=FileResponse,
    summary="Download an artifact",
    responses={200: {"content": {"application/octet-stream": {}}}, **errors(404, 422)},
)
def get_artifact(job_id: str, path: str, ctx: Ctx) -> FileResponse:
    """One file of the job directory; paths that leave it are refused (422)."""
    p = ctx.jobs.artifact_path(job_id, path)
    return FileResponse(p, filename=p.name)
