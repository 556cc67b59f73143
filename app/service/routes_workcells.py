"""``/api/v1/workcells``: list, get, create or replace (validated), delete (refused while in use)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import yaml
from fastapi import APIRouter, Body, Depends, HTTPException, Response

from app.service.auth import require_token
from app.service.context import Ctx, ServiceContext
from app.service.schemas import Name, WorkcellDetail, WorkcellSummary, errors
from toolaware_core.errors import WorkcellError
from toolaware_core.workcell import (
    BUILTIN_ROBOTS,
    Workcell,
    workcell_from_dict,
    workcell_hash,
    workcell_to_dict,
)
from toolaware_core.workcell.io import dump_workcell

router = APIRouter(prefix="/api/v1/workcells", tags=["workcells"])


def _summary(ctx: ServiceContext, name: str, wc: Workcell) -> dict[str, Any]:
    return {
        "name": name,
        "title": wc.name,
        "robot": wc.robot.model,
        "grid_shape": list(wc.grid_shape),
        "hash": workcell_hash(wc),
        "in_use_by_jobs": ctx.jobs.workcell_in_use(name),
        "in_use_by_sessions": ctx.sessions.using_workcell(name),
    }


def _load(ctx: ServiceContext, name: str) -> Workcell:
    try:
        return ctx.load_workcell(name)
    except FileNotFoundError:
        raise HTTPException(404, f"workcell {name!r} not found; see GET /api/v1/workcells") from None


@router.get("", response_model=list[WorkcellSummary], summary="List workcells")
def list_workcells(ctx: Ctx) -> list[dict[str, Any]]:
    """Every YAML file in the workcells root that loads (files that do not are skipped)."""
    out = []
    for p in sorted(Path(ctx.config.workcells_root).glob("*.yaml")):
        try:
            out.append(_summary(ctx, p.stem, ctx.load_workcell(p.stem)))
        except Exception:  # an invalid or misnamed file is not listed; GET on it tells why
            continue
    return out


@router.get("/{name}", response_model=WorkcellDetail, summary="Get one workcell", responses=errors(404, 422))
def get_workcell(name: Name, ctx: Ctx) -> dict[str, Any]:
    """Every field of the workcell, plus its hash and who uses it."""
    wc = _load(ctx, name)
    return {**_summary(ctx, name, wc), "workcell": workcell_to_dict(wc)}


def _check_robot_path(ctx: ServiceContext, wc: Workcell) -> None:
    if wc.robot.model in BUILTIN_ROBOTS:
        return
    root = Path(ctx.config.workcells_root).resolve()
    p = (root / wc.robot.model).resolve()
    if not p.is_relative_to(root):
        raise WorkcellError(
            "robot.model",
            wc.robot.model,
            f"a built-in robot {list(BUILTIN_ROBOTS)} or a .urdf path inside workcells/",
        )


@router.put(
    "/{name}",
    response_model=WorkcellDetail,
    summary="Create or replace a workcell",
    dependencies=[Depends(require_token)],
    responses={201: {"model": WorkcellDetail, "description": "created"}, **errors(400, 401, 413, 422)},
)
def put_workcell(
    name: Name,
    response: Response,
    body: Annotated[dict[str, Any], Body(description="every field of the workcell, as in its YAML file")],
    ctx: Ctx,
) -> dict[str, Any]:
    """Validate the workcell (422 naming the field) and save it atomically as ``<name>.yaml``."""
    path = ctx.workcell_path(name, must_exist=False)
    wc = workcell_from_dict(body, source_dir=Path(ctx.config.workcells_root).resolve())
    _check_robot_path(ctx, wc)
    existed = path.exists()
    text = dump_workcell(wc)
    workcell_from_dict(yaml.safe_load(text), source_dir=path.parent)  # never write what cannot load
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    response.status_code = 200 if existed else 201
    return {**_summary(ctx, name, wc), "workcell": workcell_to_dict(wc)}


@router.delete(
    "/{name}",
    status_code=204,
    summary="Delete a workcell",
    dependencies=[Depends(require_token)],
    responses=errors(401, 404, 409, 422),
)
def delete_workcell(name: Name, ctx: Ctx) -> Response:
    """Remove ``<name>.yaml``; refused (409) while a queued or running job or a session uses it."""
    try:
        path = ctx.workcell_path(name)
    except FileNotFoundError:
        raise HTTPException(404, f"workcell {name!r} not found") from None
    jobs, sessions = ctx.jobs.workcell_in_use(name), ctx.sessions.using_workcell(name)
    if jobs or sessions:
        raise HTTPException(409, f"workcell {name!r} is in use by jobs {jobs} and sessions {sessions}")
    path.unlink()
    return Response(status_code=204)
