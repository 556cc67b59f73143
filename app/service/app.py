"""The FastAPI app factory: routers, error mapping, size limits, lifespan of jobs and sessions."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import JSONResponse, Response
from fastapi.routing import APIRoute
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

import toolaware_core
from app.service.auth import require_token_for_reads
from app.service.config import ServiceConfig
from app.service.context import Ctx, ServiceContext
from app.service.limits import BodySizeLimit, clip_text
from app.service.schemas import Health
from app.service.sessions import SessionBackend, SessionManager
from toolaware_core.errors import ToolawareError, WorkcellError
from toolaware_core.jobs.errors import JobNotFound, JobParamError, JobStateError
from toolaware_core.jobs.kinds import JobKind
from toolaware_core.jobs.manager import JobManager, JobManagerConfig

API_PREFIX = "/api/v1"


def _field_error(loc_root: str, field: str, value: Any, msg: str) -> dict[str, Any]:
    loc: list[str | int] = [loc_root, *[p for p in field.replace("[", ".").replace("]", "").split(".") if p]]
    return {"loc": loc, "msg": msg, "type": "value_error", "input": clip_text(value)}


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(JobParamError)
    async def _param(_: Request, e: JobParamError) -> JSONResponse:
        return JSONResponse({"detail": [_field_error("body", e.field, e.value, str(e))]}, status_code=422)

    @app.exception_handler(WorkcellError)
    async def _wc(_: Request, e: WorkcellError) -> JSONResponse:
        return JSONResponse({"detail": [_field_error("body", e.field, e.value, str(e))]}, status_code=422)

    @app.exception_handler(ToolawareError)
    async def _other(_: Request, e: ToolawareError) -> JSONResponse:
        # any other refusal of the core (unknown scenario, bundle for another workcell, ...)
        return JSONResponse(
            {"detail": [{"loc": ["body"], "msg": str(e), "type": "value_error"}]}, status_code=422
        )

    @app.exception_handler(JobNotFound)
    async def _nf(_: Request, e: JobNotFound) -> JSONResponse:
        return JSONResponse({"detail": str(e)}, status_code=404)

    @app.exception_handler(FileNotFoundError)
    async def _fnf(_: Request, e: FileNotFoundError) -> JSONResponse:
        return JSONResponse({"detail": str(e)}, status_code=404)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, e: StarletteHTTPException) -> Response:
        if e.status_code != 405:
            return await http_exception_handler(request, e)
        # Allow lists every method of every route on this path (Starlette names only the first route's).
        allowed: set[str] = set()
        for route in request.app.router.routes:
            if isinstance(route, APIRoute):
                match, _ = route.matches(request.scope)
                if match != Match.NONE:
                    allowed |= route.methods or set()
        return JSONResponse(
            {"detail": e.detail}, status_code=405, headers={"Allow": ", ".join(sorted(allowed))}
        )

    @app.exception_handler(JobStateError)
    async def _state(_: Request, e: JobStateError) -> JSONResponse:
        return JSONResponse({"detail": str(e)}, status_code=409)


def create_app(
    config: ServiceConfig | None = None,
    session_backend: SessionBackend | None = None,
    job_kinds: dict[str, JobKind] | None = None,
    jobs: JobManager | None = None,
) -> FastAPI:
    """Build the service.

    Args:
        config: roots, limits and access settings (default: loopback, repo ``runs/`` and ``workcells/``).
        session_backend: where live loops come from (default: MuJoCo ``LiveSim`` when available,
            else the model-free kinematic loop).
        job_kinds: the job kinds offered (default: train, eval, selftest).
        jobs: an existing, started job manager to share (the studio's); the service then uses it
            and leaves it running at shutdown. One runs root can have only one manager.

    The job manager starts with the app's lifespan (records of jobs that were running when a
    previous server stopped are marked ``interrupted``) and stops with it.
    """
    cfg = config or ServiceConfig()
    Path(cfg.workcells_root).mkdir(parents=True, exist_ok=True)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        own = jobs is None
        manager = jobs or JobManager(
            JobManagerConfig(
                runs_root=Path(cfg.runs_root),
                workcells_root=Path(cfg.workcells_root),
                max_concurrent=cfg.max_concurrent_jobs,
                poll_s=cfg.job_poll_s,
            ),
            kinds=job_kinds,
        )
        manager.start()
        app.state.ctx = ServiceContext(
            config=cfg,
            jobs=manager,
            sessions=SessionManager(
                session_backend, max_sessions=cfg.max_sessions, allow_real=cfg.allow_real_robot
            ),
        )
        try:
            yield
        finally:
            app.state.ctx.sessions.stop_all()
            if own:
                manager.stop()

    app = FastAPI(
        title="Toolaware service",
        version=toolaware_core.__version__ if hasattr(toolaware_core, "__version__") else "0.1.0",
        description="Workcells, training and evaluation jobs, and live tool-aware collision-avoidance sessions.",
        lifespan=lifespan,
        dependencies=[Depends(require_token_for_reads)],
    )
    _install_error_handlers(app)
    app.add_middleware(BodySizeLimit, max_bytes=cfg.max_request_bytes)

    from app.service import routes_jobs, routes_sessions, routes_workcells

    app.include_router(routes_workcells.router)
    app.include_router(routes_jobs.router)
    app.include_router(routes_sessions.router)

    @app.get(f"{API_PREFIX}/health", response_model=Health, tags=["service"], summary="Service status")
    def health(ctx: Ctx) -> dict[str, Any]:
        """Liveness, version, counts of jobs and sessions, and whether a token is required."""
        return {
            "version": app.version,
            "session_backend": ctx.sessions.backend.name,
            "jobs_running": ctx.jobs.running_count(),
            "jobs_queued": len(ctx.jobs.list("queued")),
            "sessions": len(ctx.sessions.list()),
            "auth": ctx.config.token is not None,
            "real_robot": ctx.config.allow_real_robot,
        }

    return app
