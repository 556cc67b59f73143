"""Pydantic request and response bodies of the REST API (``/api/v1``)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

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
    real_robot: bool = Field(
        default=False,
        description="whether real-robot sessions are allowed (toolaware serve --allow-real-robot)",
    )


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
REAL_FIELDS = (
    "robot", "robot_ip", "robot_index", "rpc_timeout_ms", "camera", "camera_name", "controller",
    "dry_run", "speed_scale", "heartbeat_timeout_s", "cloud_timeout_s",
)  # fmt: skip
"""Fields of ``SessionCreate`` that only a real-robot session (``driver: real``) takes."""
SIM_FIELDS = ("scenario", "seed")
"""Fields of ``SessionCreate`` that only a simulated session (``driver: sim``) takes."""


class SessionCreate(Strict):
    """Start a live session: a simulated cell (``driver: sim``) or a real arm and camera (``driver: real``)."""

    workcell: Name
    model: Annotated[str, Field(max_length=512)] | None = Field(
        default=None,
        description="model bundle path relative to the runs root ('<job id>/bundle.pt'); null: the shipped model",
    )
    scenario: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")] = "free"
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0
    driver: Literal["sim", "real"] = Field(
        default="sim",
        description="'sim': a simulated cell; 'real': a real arm (needs a server started with --allow-real-robot)",
    )
    # ---- driver 'real' only
    robot: Literal["indy"] = Field(default="indy", description="real: robot driver (Indy7 over IndyDCP3)")
    robot_ip: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9.-]{0,252}(:[0-9]{1,5})?$")] | None = (
        Field(
            default=None,
            description="real (required): controller address, HOST (standard ports) or HOST:PORT",
        )
    )
    robot_index: Literal[0, 1] = Field(default=0, description="real: IndyDCP3 robot index (0: ports 2000x)")
    rpc_timeout_ms: Annotated[float, Field(ge=1.0, le=5000.0, allow_inf_nan=False)] = Field(
        default=100.0, description="real: deadline of every robot call [ms]"
    )
    camera: Annotated[str, Field(pattern=r"^(realsense(:[A-Za-z0-9_-]{1,64})?|recorded:[^\x00]{1,512})$")] = (
        Field(
            default="realsense",
            description="real: 'realsense', 'realsense:SERIAL', or 'recorded:PATH' (an npz under the runs root)",
        )
    )
    camera_name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")] | None = Field(
        default=None, description="real: workcell camera (null: the first)"
    )
    controller: Literal["ours", "ik"] = Field(
        default="ours",
        description="real: 'ours' (learned, with 'model') or 'ik' (no avoidance, commissioning)",
    )
    dry_run: bool = Field(
        default=True, description="real: compute and stream commands, send nothing to the robot"
    )
    speed_scale: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = Field(
        default=0.5, description="real: multiplies the controller's joint and flange speed limits"
    )
    heartbeat_timeout_s: Annotated[float, Field(ge=0.05, le=10.0, allow_inf_nan=False)] = Field(
        default=1.0,
        description="real: dead-man, the robot holds when the client sent nothing to the session for this long [s]",
    )
    cloud_timeout_s: Annotated[float, Field(gt=0.0, le=5.0, allow_inf_nan=False)] | None = Field(
        default=None, description="real: dead-man, hold on a cloud older than this [s] (null: the workcell's)"
    )

    @model_validator(mode="after")
    def _fields_of_the_driver(self) -> SessionCreate:
        given = self.model_fields_set
        if self.driver == "sim":
            extra = [f for f in REAL_FIELDS if f in given]
            if extra:
                raise ValueError(f"{', '.join(extra)}: only for driver 'real'; got driver 'sim'")
            return self
        extra = [f for f in SIM_FIELDS if f in given]
        if extra:
            raise ValueError(f"{', '.join(extra)}: only for driver 'sim'; got driver 'real'")
        if self.robot_ip is None:
            raise ValueError("robot_ip: required for driver 'real'; allowed: 'HOST' or 'HOST:PORT'")
        from toolaware_core.drivers.errors import DriverError
        from toolaware_core.drivers.indy import parse_address

        try:
            parse_address(self.robot_ip)
        except DriverError as e:
            raise ValueError(str(e)) from None
        if self.controller != "ours" and self.model is not None:
            raise ValueError(f"model: only for controller 'ours'; got controller {self.controller!r}")
        return self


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
    driver: Literal["sim", "real"] = "sim"
    real: dict[str, Any] | None = Field(
        default=None,
        description="real sessions: robot, robot_ip, camera, controller, dry_run, speed_scale, heartbeat_timeout_s, ...",
    )


class SessionState(SessionInfo):
    """A session's latest frame and loop statistics."""

    status: Literal["starting", "running", "holding", "fault"] = Field(
        description="'fault': the loop stopped (see loop_error; a real arm was told to hold); 'holding': the last"
        " frame holds (dead-man rule or controller fault)"
    )
    heartbeat_age_s: float | None = Field(
        default=None,
        description="real sessions: seconds since the last heartbeat (any authenticated request)",
    )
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


class HeartbeatAck(BaseModel):
    """The dead-man timer of a real session was reset."""

    status: str = Field(description="the session's status (as in GET /sessions/{id})")
    heartbeat_timeout_s: float | None = Field(description="send the next one sooner than this [s]; null: sim")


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
    403: "not allowed on this server (real-robot sessions: start it with --allow-real-robot)",
    404: "not found",
    409: "conflict with the current state (in use, already finished)",
    413: "request body too large",
    422: "invalid input; detail names the field, the value and what is allowed",
    429: "too many sessions or queued jobs",
    502: "the robot controller cannot be reached, or is in an error state",
    503: "the robot driver is not installed on the server",
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries for these error status codes."""
    return {c: {"model": ErrorBody, "description": _ERROR_TEXT[c]} for c in codes}
