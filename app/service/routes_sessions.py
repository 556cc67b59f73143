"""``/api/v1/sessions``: live sessions (simulated or real), their commands, state and WebSocket stream.

Every request to a session that carries the token (any request, when the server has none), and every
message a client sends on its stream, is an operator heartbeat: a real session whose client went
silent for ``heartbeat_timeout_s`` holds (docs/service.md, "Real-robot sessions").
"""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request, WebSocket, WebSocketDisconnect

from app.service.auth import authenticated, require_token, websocket_allowed
from app.service.context import Ctx, ServiceContext
from app.service.real_session import RealSessionOptions
from app.service.schemas import (
    CommandAck,
    HeartbeatAck,
    ModeCommand,
    SessionCreate,
    SessionInfo,
    SessionState,
    TargetCommand,
    ToolCommand,
    errors,
)
from app.service.sessions import RealRobotRefused, RobotInUse, Session, SessionRequest
from toolaware_core.drivers.errors import CameraError, DriverError, DriverNotInstalled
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
        "driver": "sim" if s.request.real is None else "real",
        "real": None if s.request.real is None else s.request.real.summary(),
    }


def _get(ctx: ServiceContext, sid: str, beat: bool = True) -> Session:
    """The session; ``beat``: the request is authenticated, so it is also an operator heartbeat."""
    s = ctx.sessions.get(sid)
    if s is None:
        raise HTTPException(404, f"session {sid!r} not found; see GET /api/v1/sessions")
    if beat:
        s.heartbeat()
    return s


def _real_options(body: SessionCreate, ctx: ServiceContext) -> RealSessionOptions:
    """The real-robot fields of the request (a recorded cloud must be a file under the runs root)."""
    if not ctx.config.allow_real_robot:
        raise HTTPException(
            403,
            "real-robot sessions are off on this server; start it with 'toolaware serve --allow-real-robot"
            " --token ...' (ServiceConfig.allow_real_robot=True)",
        )
    kind, _, rel = body.camera.partition(":")
    path = None
    if kind == "recorded":
        path = inside(Path(ctx.config.runs_root), rel, "camera")
        if not path.is_file():
            raise JobParamError(
                "camera", body.camera, "'recorded:PATH' with PATH an existing .npz under runs/"
            )
    assert body.robot_ip is not None  # the schema requires it for driver 'real'
    return RealSessionOptions(
        robot=body.robot,
        robot_ip=body.robot_ip,
        robot_index=body.robot_index,
        rpc_timeout_s=body.rpc_timeout_ms / 1e3,
        camera=body.camera,
        recorded_path=path,
        camera_name=body.camera_name,
        controller=body.controller,
        dry_run=body.dry_run,
        speed_scale=body.speed_scale,
        heartbeat_timeout_s=body.heartbeat_timeout_s,
        cloud_timeout_s=body.cloud_timeout_s,
    )


@router.post(
    "",
    status_code=201,
    response_model=SessionInfo,
    summary="Start a live session",
    dependencies=[Depends(require_token)],
    responses=errors(400, 401, 403, 404, 409, 413, 422, 429, 502, 503),
)
def create_session(body: SessionCreate, ctx: Ctx) -> dict[str, Any]:
    """Start a simulated cell (``driver: sim``), or a real arm (``driver: real``, dry run by default),
    running the controller at the workcell's control rate."""
    real = _real_options(body, ctx) if body.driver == "real" else None  # 403 first, before anything opens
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
        workcell_name=body.workcell, model_path=model, scenario=body.scenario, seed=body.seed, real=real
    )
    try:
        s = ctx.sessions.start(wc, req)
    except RealRobotRefused as e:
        raise HTTPException(403, str(e)) from None
    except RobotInUse as e:
        raise HTTPException(409, str(e)) from None
    except RuntimeError as e:
        raise HTTPException(429, str(e)) from None
    except CameraError as e:
        raise JobParamError("camera", body.camera, str(e)) from None
    except DriverNotInstalled as e:
        raise HTTPException(503, str(e)) from None
    except DriverError as e:  # unreachable, timed out, or in an error state: nothing was left open
        raise HTTPException(502, f"{type(e).__name__}: {e}") from None
    return _info(s)


@router.get("", response_model=list[SessionInfo], summary="List sessions")
def list_sessions(ctx: Ctx) -> list[dict[str, Any]]:
    """Running sessions, oldest first."""
    return [_info(s) for s in ctx.sessions.list()]


@router.get("/{sid}", response_model=SessionState, summary="Session state", responses=errors(404))
def get_session(sid: str, ctx: Ctx, request: Request) -> dict[str, Any]:
    """Latest frame (critic values, branch, latency, pose), loop statistics and status.

    With the token (or on a server without one) this read is also a heartbeat of a real session.
    """
    s = _get(ctx, sid, beat=authenticated(request))
    return {**_info(s), **s.state()}


@router.post(
    "/{sid}/heartbeat",
    response_model=HeartbeatAck,
    summary="Operator heartbeat",
    dependencies=[Depends(require_token)],
    responses=errors(401, 404),
)
def post_heartbeat(sid: str, ctx: Ctx) -> dict[str, Any]:
    """Reset the dead-man timer of a real session (any authenticated request to it does the same)."""
    s = _get(ctx, sid)
    real = s.request.real
    return {
        "status": s.state()["status"],
        "heartbeat_timeout_s": None if real is None else real.heartbeat_timeout_s,
    }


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
    """Stop the loop and close its streams (a real session: after its driver is closed)."""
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
    Every message the client sends (any text, e.g. ``"hb"``) is an operator heartbeat.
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

    async def send() -> None:
        while True:
            text = await q.get()
            if text == "":
                await ws.close(code=1000, reason="session stopped")
                return
            await ws.send_text(text)

    async def listen() -> None:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            s.heartbeat()

    tasks = [asyncio.ensure_future(send()), asyncio.ensure_future(listen())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError):
                await t
        s.unsubscribe(q)
