"""Pydantic request and response bodies of the REST API (``/api/v1``)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Position3 = Annotated[list[Annotated[float, Field(ge=-5.0, le=5.0)]], Field(min_length=3, max_length=3)]
Angles3 = Annotated[list[Annotated[float, Field(ge=-7.0, le=7.0)]], Field(min_length=3, max_length=3)]
Size3 = Annotated[list[Annotated[float, Field(gt=0.0, le=1.0)]], Field(min_length=3, max_length=3)]
Offset3 = Annotated[list[Annotated[float, Field(ge=-1.0, le=1.0)]], Field(min_length=3, max_length=3)]
ParamValue = bool | int | float | str
Name = Annotated[
    str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$", description="workcell name (file stem)")
]


class Strict(BaseModel):
    """Refuse unknown fields."""

    model_config = ConfigDict(extra="forbid")


# ------------------------------------------------------------------ health
class Health(BaseModel):
    """Service status."""

    status: Literal["ok"] = "ok"
    version: str
    session_backend: str = Field(
        description="'mujoco' (runtime LiveSim) or 'kinematic' (nominal IK, no model)"
    )
    jobs_running: int
    jobs_queued: int
    sessions: int
    auth: bool = Field(description="whether mutating endpoints and streams need a bearer token")


# ------------------------------------------------------------------ workcells
class WorkcellSummary(BaseModel):
    """One workcell in a listing."""

    name: str
    title: str = Field(description="the workcell's own name field")
    robot: str
    grid_shape: list[int]
    hash: str = Field(description="workcell hash a model bundle must match")
    in_use_by_jobs: list[str]
    in_use_by_sessions: list[str]


class WorkcellDetail(WorkcellSummary):
    """A workcell with every field (the YAML file's content as JSON)."""

    workcell: dict[str, Any]


# ------------------------------------------------------------------ jobs
class ParamInfo(BaseModel):
    """One parameter of a job kind."""

    name: str
    type: str
    default: Any
    doc: str
    allowed: str


class JobKindInfo(BaseModel):
    """A job kind offered by the service."""

    name: str
    description: str
    workcell: str = Field(description="'required', 'optional' or 'none'")
    params: list[ParamInfo]


class JobCreate(Strict):
    """Submit a job. ``budget_minutes`` and ``device`` are shorthands merged into ``params``."""

    kind: Annotated[str, Field(max_length=32, description="a job kind: train, eval, selftest")]
    workcell: Name | None = None
    budget_minutes: Annotated[float, Field(gt=0, le=7 * 24 * 60, allow_inf_nan=False)] | None = None
    device: Literal["auto", "cpu", "cuda"] | None = None
    params: Annotated[dict[Annotated[str, Field(max_length=64)], ParamValue], Field(max_length=32)] = Field(
        default_factory=dict
    )


class Job(BaseModel):
    """A job record: status, progress, metrics."""

    id: str
    kind: str
    workcell: str | None
    params: dict[str, Any]
    argv: list[str] = Field(description="the toolaware words the child process runs")
    status: Literal["queued", "running", "succeeded", "failed", "cancelled", "interrupted"]
    created_at: float
    started_at: float | None
    finished_at: float | None
    pid: int | None
    returncode: int | None
    fraction: float
    eta_s: float | None
    message: str | None
    metrics: dict[str, float]
    artifacts: list[dict[str, str]]
    error: str | None


class JobLog(BaseModel):
    """A slice of a job's log file."""

    text: str
    offset: int = Field(description="byte offset this slice starts at")
    next_offset: int = Field(description="pass as ?offset= to read on")
    size: int = Field(description="current size of the log [bytes]")


class Artifact(BaseModel):
    """A file in a job's directory."""

    path: str
    kind: str
    size: int
    declared: bool = Field(description="announced by the job with an ARTIFACT line")


# ------------------------------------------------------------------ sessions
class SessionCreate(Strict):
    """Start a live simulated session."""

    workcell: Name
    model: Annotated[str, Field(max_length=512)] | None = Field(
        default=None,
        description="model bundle path relative to the runs root ('<job id>/bundle.pt'); null: the shipped model",
    )
    scenario: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")] = "free"
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0
    driver: Literal["sim"] = Field(default="sim", description="'sim' (a real driver later, same endpoint)")


class SessionInfo(BaseModel):
    """A session's identity and fixed properties."""

    id: str
    workcell: str
    backend: str
    scenario: str
    model: str | None = Field(
        description="bundle the loop runs, 'untrained', or 'none (...)' for model-free loops"
    )
    rate_hz: float
    joint_names: list[str]
    grid_shape: list[int]
    created_at: float
    stream: str = Field(description="WebSocket path of the stream")


class SessionState(SessionInfo):
    """A session's latest frame and loop statistics."""

    frame: dict[str, Any] | None
    command_seq: int
    applied_seq: int
    ticks: int
    rate_hz_measured: float | None
    tick_interval_p99_ms: float | None
    subscribers: int
    loop_error: str | None = Field(default=None, description="why the control loop thread stopped, if it did")


class TargetCommand(Strict):
    """Target flange pose in the robot base frame."""

    xyz: Position3 = Field(description="position [m], each within +-5")
    rpy: Angles3 = Field(
        default_factory=lambda: [0.0, 0.0, 0.0], description="roll, pitch, yaw [rad], within +-7"
    )


class ModeCommand(Strict):
    """Interaction mode."""

    mode: Literal["engage", "protective"]


class ToolCommand(Strict):
    """Tool box attached to the flange (flange frame)."""

    size: Size3 = Field(description="edge lengths [m], each in (0, 1]")
    offset: Offset3 = Field(description="box centre [m], each within +-1")


class CommandAck(BaseModel):
    """A command was handed to the loop; frames with ``applied_seq >= seq`` show its effect."""

    seq: int


# ------------------------------------------------------------------ documented errors
class ErrorBody(BaseModel):
    """An error: ``detail`` is a message, or a list of field errors (``loc``, ``msg``) for 422."""

    detail: str | list[dict[str, Any]]


_ERROR_TEXT = {
    400: "the body is not valid JSON (or not the declared content type)",
    401: "missing or wrong bearer token",
    404: "not found",
    409: "conflict with the current state (in use, already finished)",
    413: "request body too large",
    422: "invalid input; detail names the field, the value and what is allowed",
    429: "too many sessions or queued jobs",
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries for these error status codes."""
    return {c: {"model": ErrorBody, "description": _ERROR_TEXT[c]} for c in codes}
