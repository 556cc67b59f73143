"""Job kinds: a small registry of typed parameter lists and argv builders.

A kind turns validated parameters into the ``toolaware`` words a child process runs
(``python -m app <words>``). The manager never runs anything else, so a request can only start
the commands registered here, with values that passed the parameter checks.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from toolaware_core.jobs.errors import JobParamError

ParamType = Literal["int", "float", "str", "bool"]


@dataclass(frozen=True)
class ParamSpec:
    """One parameter of a job kind."""

    name: str
    """Parameter name in the request's ``params`` object."""
    type: ParamType
    """Value type; ints are accepted where floats are expected."""
    default: Any
    """Value when the request leaves it out (None: optional and absent)."""
    doc: str
    """One line saying what it does, with its unit."""
    min: float | None = None
    """Smallest allowed value (numbers), or shortest length (strings)."""
    max: float | None = None
    """Largest allowed value (numbers), or longest length (strings)."""
    choices: tuple[str, ...] = ()
    """Allowed values of a string parameter (empty: any string within the length bounds)."""

    def allowed(self) -> str:
        """Human text of what the parameter accepts."""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lo = "-inf" if self.min is None else f"{self.min:g}"
        hi = "inf" if self.max is None else f"{self.max:g}"
        if self.type == "str":
            return f"a string of {lo} to {hi} characters"
        if self.type == "bool":
            return "true or false"
        return f"{'an integer' if self.type == 'int' else 'a number'} in [{lo}, {hi}]"

    def check(self, value: Any, prefix: str = "params.") -> Any:
        """Return the value converted to the parameter's type, or raise :class:`JobParamError`."""
        field = prefix + self.name
        if self.type == "bool":
            if not isinstance(value, bool):
                raise JobParamError(field, value, self.allowed())
            return value
        if self.type in ("int", "float"):
            ok = isinstance(value, int) or (self.type == "float" and isinstance(value, float))
            if isinstance(value, bool) or not ok or value != value:
                raise JobParamError(field, value, self.allowed())
            if (self.min is not None and value < self.min) or (self.max is not None and value > self.max):
                raise JobParamError(field, value, self.allowed())
            return float(value) if self.type == "float" else int(value)
        if not isinstance(value, str):
            raise JobParamError(field, value, self.allowed())
        if self.choices and value not in self.choices:
            raise JobParamError(field, value, self.allowed())
        if (self.min is not None and len(value) < self.min) or (
            self.max is not None and len(value) > self.max
        ):
            raise JobParamError(field, value, self.allowed())
        return value


@dataclass(frozen=True)
class JobContext:
    """What an argv builder may use besides the parameters."""

    job_id: str
    """The job's id."""
    job_dir: Path
    """The job's own directory (exists; logs and artifacts go there)."""
    workcell_path: Path | None
    """Resolved workcell YAML file inside the workcells root, or None."""
    runs_root: Path
    """The runs root (for resolving references to other jobs' artifacts)."""


ArgvBuilder = Callable[[Mapping[str, Any], JobContext], list[str]]


@dataclass(frozen=True)
class JobKind:
    """A kind of job: its parameters and how to turn them into ``toolaware`` words."""

    name: str
    """Kind name used in requests (``train``, ``eval``, ``selftest``)."""
    description: str
    """One line for listings and the API docs."""
    params: tuple[ParamSpec, ...]
    """Accepted parameters (anything else is refused)."""
    build_argv: ArgvBuilder
    """Parameters + context -> the words after ``python -m app``."""
    workcell: Literal["required", "optional", "none"] = "required"
    """Whether a request must, may or must not name a workcell."""
    module: str = "app"
    """Module the child runs with ``python -m`` (``app``: the ``toolaware`` CLI, argv = its words)."""

    def validate(self, raw: Mapping[str, Any] | None) -> dict[str, Any]:
        """Check the request's parameters; returns every parameter with defaults filled in.

        Raises:
            JobParamError: unknown parameter, wrong type or out of range.
        """
        raw = dict(raw or {})
        specs = {p.name: p for p in self.params}
        unknown = sorted(set(raw) - set(specs))
        if unknown:
            raise JobParamError(
                f"params.{unknown[0]}", raw[unknown[0]], f"a parameter of {self.name!r}: {sorted(specs)}"
            )
        out: dict[str, Any] = {}
        for name, spec in specs.items():
            if name in raw and raw[name] is not None:
                out[name] = spec.check(raw[name])
            else:
                out[name] = spec.default
        return out


def _selftest_argv(p: Mapping[str, Any], ctx: JobContext) -> list[str]:
    # run as ``python -m app.commands.jobs_selftest`` (same options as ``toolaware jobs selftest``):
    # it starts in a fraction of a second, without building every command's parser
    argv = ["--steps", str(p["steps"]), "--step-seconds", repr(p["step_seconds"])]
    if p["fail_at"] >= 0:
        argv += ["--fail-at", str(p["fail_at"]), "--exit-code", str(p["exit_code"])]
    if ctx.workcell_path is not None:
        argv += ["--workcell", str(ctx.workcell_path)]
    return argv


def _train_argv(p: Mapping[str, Any], ctx: JobContext) -> list[str]:
    """``toolaware train`` (toolaware_core.jobs.train_pipeline): it writes into ``$TOOLAWARE_JOB_DIR``."""
    assert ctx.workcell_path is not None
    argv = ["train", "--workcell", str(ctx.workcell_path), "--budget-minutes", repr(p["budget_minutes"])]
    argv += ["--device", p["device"], "--seed", str(p["seed"]), "--episodes", str(p["episodes"])]
    if p["smoke"]:
        argv.append("--smoke")
    return argv


def _resolve_run_file(ref: str, ctx: JobContext, field: str) -> Path:
    """A path relative to the runs root that must stay inside it and exist."""
    root = ctx.runs_root.resolve()
    p = (root / ref).resolve()
    if not p.is_relative_to(root) or not p.is_file():
        raise JobParamError(field, ref, "an existing file under the runs root, e.g. '<job id>/bundle.pt'")
    return p


def _eval_argv(p: Mapping[str, Any], ctx: JobContext) -> list[str]:
    """``toolaware eval policy`` (prints its JSON result to the log)."""
    assert ctx.workcell_path is not None
    argv = ["eval", "policy", "--workcell", str(ctx.workcell_path), "--device", p["device"]]
    if p["bundle"]:
        argv += ["--bundle", str(_resolve_run_file(p["bundle"], ctx, "params.bundle"))]
    argv += ["--episodes", str(p["episodes"]), "--json"]
    if p["random"]:
        argv.append("--random")
    return argv


_DEVICE = ParamSpec(
    "device", "str", "auto", "torch device for training/inference", choices=("auto", "cpu", "cuda")
)
_SEED = ParamSpec("seed", "int", 0, "random seed", min=0, max=2**31 - 1)

SELFTEST_KIND = JobKind(
    name="selftest",
    description="a bounded job that prints progress lines and can fail on request (tests the manager)",
    params=(
        ParamSpec("steps", "int", 20, "number of steps", min=1, max=100_000),
        ParamSpec("step_seconds", "float", 0.05, "sleep per step [s]", min=0.0, max=60.0),
        ParamSpec(
            "fail_at", "int", -1, "step at which to exit with an error (-1: never)", min=-1, max=100_000
        ),
        ParamSpec("exit_code", "int", 3, "exit status when failing on request", min=1, max=255),
    ),
    build_argv=_selftest_argv,
    workcell="optional",
    module="app.commands.jobs_selftest",
)
TRAIN_KIND = JobKind(
    name="train",
    description="train perception, critics and policy for a workcell (writes a model bundle)",
    params=(
        ParamSpec(
            "budget_minutes", "float", 20.0, "wall-clock training budget [min]", min=0.1, max=7 * 24 * 60
        ),
        _DEVICE,
        _SEED,
        ParamSpec("episodes", "int", 1000, "evaluation episodes per mode after training", min=1, max=100_000),
        ParamSpec("smoke", "bool", False, "small CPU configuration (finishes in minutes)"),
    ),
    build_argv=_train_argv,
)
EVAL_KIND = JobKind(
    name="eval",
    description="evaluate a trained policy (paper Table II protocol); the JSON result is in the log",
    params=(
        ParamSpec(
            "bundle",
            "str",
            "",
            "model bundle, relative to the runs root, e.g. '<job id>/bundle.pt' ('' = models/<workcell>.pt)",
            max=512,
        ),
        ParamSpec("episodes", "int", 200, "evaluation episodes per mode", min=1, max=100_000),
        _DEVICE,
        ParamSpec("random", "bool", False, "also evaluate uniformly random residuals"),
    ),
    build_argv=_eval_argv,
)

DEFAULT_KINDS: dict[str, JobKind] = {k.name: k for k in (TRAIN_KIND, EVAL_KIND, SELFTEST_KIND)}
"""The kinds the service offers by default."""
