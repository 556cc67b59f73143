"""``/api/v1/sessions``: live simulated sessions, their commands, state and WebSocket stream."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, WebSocket, WebSocketDisconnect

from app.service.auth import require_token, websocket_allowed
from app.service.context import Ctx, ServiceContext
from app.service.schemas import (
    CommandAck,
    ModeCommand,
    SessionCreate,
    SessionInfo,
    SessionState,
    TargetCommand,
    ToolCommand,
    errors,
)
from app.service.sessions import Session, SessionRequest
from toolaware_core.jobs.errors import JobParamError
from toolaware_core.jobs.paths import inside

router = APIRouter(prefix="/api/v1/sessions", tags=["sessions"])


def _info(s: Session) -> dict[str, Any]:
    wc = s.workcell
    return {
        "id": s.id,
        "workcell": s.request.workcell_name,
        "backend": s.backend,
        "scenario": s.request.scenario,
        "model": s.model,
        "rate_hz": wc.control.rate_hz,
        "joint_names": list(s.joint_names),
        "grid_shape": list(wc.grid_shape),
        "created_at": s.created_at,
        "stream": f"/api/v1/sessions/{s.id}/stream",
    }


def _get(ctx: ServiceContext, sid: str) -> Session:
    s = ctx.sessions.get(sid)
    if s is None:
        raise HTTPException(404, f"session {sid!r} not found; see GET /api/v1/sessions")
    return s


@router.post(
    "",
    status_code=201,
    response_model=SessionInfo,
    summary="Start a live session",
    dependencies=[Depends(require_token)],
    responses=errors(400, 401, 404, 413, 422, 429),
)
def create_session(body: SessionCreate, ctx: Ctx) -> dict[str, Any]:
    """Start a simulated cell running the controller at the workcell's control rate."""
    try:
        wc = ctx.load_workcell(body.workcell)
    except FileNotFoundError:
        raise HTTPException(404, f"workcell {body.workcell!r} not found") from None
    model: Path | None = None
    if body.model is not None:
        model = inside(Path(ctx.config.runs_root), body.model, "model")
        if not model.is_file():
            raise JobParamError(
                "model", body.model, "an existing bundle file under runs/, e.g. '<job id>/bundle.pt'"
            )
    if len(ctx.sessions.list()) >= ctx.sessions.max_sessions:
        raise HTTPException(429, f"at most {ctx.sessions.max_sessions} sessions at once; stop one first")
    req = SessionRequest(
        workcell_name=body.workcell, model_path=model, scenario=body.scenario, seed=body.seed
    )
    try:
        s = ctx.sessions.start(wc, req)
    except RuntimeError as e:
        raise HTTPException(429, str(e)) from None
    return _info(s)


@router.get("", response_model=list[SessionInfo], summary="List sessions")
def list_sessions(ctx: Ctx) -> list[dict[str, Any]]:
    """Running sessions, oldest first."""
    return [_info(s) for s in ctx.sessions.list()]


@router.get("/{sid}", response_model=SessionState, summary="Session state", responses=errors(404))
def get_session(sid: str, ctx: Ctx) -> dict[str, Any]:
    """Latest frame (critic values, branch, latency, pose) and loop statistics."""
    s = _get(ctx, sid)
    return {**_info(s), **s.state()}


@router.put(
    "/{sid}/target",
    response_model=CommandAck,
    summary="Set the target pose",
    dependencies=[Depends(require_token)],
    responses=errors(400, 401, 404, 413, 422),
)
def put_target(sid: str, body: TargetCommand, ctx: Ctx) -> dict[str, int]:
    """Target flange pose in the robot base frame; used from the next control tick."""
    return {"seq": _get(ctx, sid).set_target(body.xyz, body.rpy)}


@router.put(
    "/{sid}/mode",
    response_model=CommandAck,
    summary="Set the interaction mode",
    dependencies=[Depends(require_token)],
    responses=errors(400, 401, 404, 413, 422),
)
def put_mode(sid: str, body: ModeCommand, ctx: Ctx) -> dict[str, int]:
    """``engage`` (the tool may touch) or ``protective`` (the tool box counts as body)."""
    return {"seq": _get(ctx, sid).set_mode(body.mode)}


@router.put(
    "/{sid}/tool",
    response_model=CommandAck,
    summary="Set the tool box",
    dependencies=[Depends(require_token)],
    responses=errors(400, 401, 404, 413, 422),
)
def put_tool(sid: str, body: ToolCommand, ctx: Ctx) -> dict[str, int]:
    """Tool box size and offset in the flange frame [m]."""
    return {"seq": _get(ctx, sid).set_tool(body.size, body.offset)}


@router.delete(
    "/{sid}",
    status_code=204,
    summary="Stop a session",
    dependencies=[Depends(require_token)],
    responses=errors(400, 401, 404, 413, 422),
)
def delete_session(sid: str, ctx: Ctx) -> None:
    """Stop the loop and close its streams."""
    if not ctx.sessions.stop(sid):
        raise HTTPException(404, f"session {sid!r} not found")


@router.websocket("/{sid}/stream")
async def stream(
    ws: WebSocket,
    sid: str,
    every: Annotated[
        int, Query(ge=1, le=1000, description="send every N-th control tick (1: full rate)")
    ] = 1,
    occupancy: Annotated[bool, Query(description="include occupied voxel indices")] = False,
) -> None:
    """One JSON frame per control tick (or every N-th): critic values, branch, latency, occupancy.

    Needs the token (``Authorization: Bearer`` or ``?token=``) when the service has one.
    Close codes: 4401 unauthorized, 4404 no such session, 1000 session stopped.
    """
    if not websocket_allowed(ws):
        await ws.close(code=4401, reason="missing or wrong token")
        return
    s = ws.app.state.ctx.sessions.get(sid)
    if s is None:
        await ws.close(code=4404, reason=f"session {sid!r} not found")
        return
    await ws.accept()
    q = s.subscribe(every=every, occupancy=occupancy)
    try:
        while True:
            text = await q.get()
            if text == "":
                await ws.close(code=1000, reason="session stopped")
                return
            await ws.send_text(text)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        s.unsubscribe(q)
