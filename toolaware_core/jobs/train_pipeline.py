"""One command trains everything for a workcell: perception -> policy -> evaluation -> ``runs/<id>/``.

Phases (each resumable: re-running with the same ``run_dir`` continues from its checkpoints):

1. **perception**: :func:`toolaware_core.perception.train.train_perception` on nominal-controller rollouts
   (``run_dir/perception/bundle.pt``);
2. **policy**: P3O (:func:`toolaware_core.policy.runner.train_policy`) with the perception frozen
   (``run_dir/policy/``: checkpoint and TensorBoard logs);
3. **evaluation**: the paper's Table II protocol (:func:`toolaware_core.policy.evaluate.evaluate`) for
   ``ours``, ``rl_only`` and ``ik_only`` (and ``random`` in smoke runs);
4. **bundle and report**: ``run_dir/bundle.pt`` (perception + policy + metrics), ``run_dir/report.json``
   and ``run_dir/report.md``.

The time budget is split between the phases by :class:`PipelineConfig`. Progress: tqdm bars on stderr and
``PROGRESS`` / ``ARTIFACT`` lines (docs/service.md) on stdout. Nothing here imports pinocchio, mujoco,
warp or the app: it runs on the GPU box as ``python -m toolaware_core.jobs.train_pipeline``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import math
import os
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.jobs.progress import emit_artifact, emit_progress, job_dir
from toolaware_core.jobs.train_options import add_pipeline_arguments
from toolaware_core.perception.near_points import reads_near_points
from toolaware_core.policy.bundle_io import flatten_metrics, load_policy, policy_section
from toolaware_core.policy.config import P3OConfig
from toolaware_core.policy.evaluate import CONTROLLERS, EvalConfig, evaluate
from toolaware_core.policy.observer import PerceptionMemory
from toolaware_core.policy.runner import TrainResult, train_policy
from toolaware_core.workcell import Workcell, load_workcell, workcell_hash

REPORT_KEYS = ("success", "collision", "tool_violation")
"""Metrics shown in the report tables."""


@dataclass(frozen=True)
class PipelineConfig:
    """How one ``toolaware train`` run spends its budget."""

    budget_minutes: float = 20.0
    """Wall-clock budget of the whole run [min] (perception + policy + evaluation)."""
    perception_share: float = 0.3
    """Share of the budget for perception training."""
    evaluation_minutes: float = 1.5
    """Time reserved for evaluation and writing the report [min]; the policy gets the rest."""
    eval_episodes: int = 1000
    """Evaluation episodes per mode (each controller runs the same ones)."""
    smoke: bool = False
    """Small CPU configuration (perception and policy ``smoke`` presets, few evaluation episodes)."""
    device: str = "auto"
    """``cpu``, ``cuda`` or ``auto`` (CUDA when available)."""
    seed: int = 0
    """Seed of training (evaluation uses its own seeds)."""
    policy_envs: int | None = None
    """Override of the policy's ``num_envs`` (None: the preset's)."""
    perception_bundle: str | None = None
    """Reuse the perception of this bundle (skip phase 1), e.g. one trained by ``toolaware train perception``."""
    out: str | None = None
    """Also write the final bundle here (e.g. ``models/<workcell>.pt``)."""
    policy_iterations: int | None = None
    """Bound on P3O iterations (None: the time budget decides)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.budget_minutes) and self.budget_minutes > 0):
            raise ToolawareError(f"budget_minutes: got {self.budget_minutes!r}; allowed: a number > 0")
        if not 0.0 < self.perception_share < 1.0:
            raise ToolawareError(f"perception_share: got {self.perception_share!r}; allowed: (0, 1)")
        if self.eval_episodes < 1:
            raise ToolawareError(f"eval_episodes: got {self.eval_episodes!r}; allowed: an integer >= 1")
        if self.device not in ("cpu", "cuda", "auto"):
            raise ToolawareError(f"device: got {self.device!r}; allowed: 'cpu', 'cuda' or 'auto'")


THREADS_ENV = "TOOLAWARE_TORCH_THREADS"
"""Environment variable: torch CPU threads for training and evaluation on the CPU (default 1)."""


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when available, else ``cpu``; ``cuda`` without a GPU is an error.

    On the CPU, torch is limited to ``$TOOLAWARE_TORCH_THREADS`` threads (default 1): the batched world's
    many small ops run 20x slower with several threads when the cores are shared (measured here).
    """
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ToolawareError("device: got 'cuda'; allowed: 'cpu' (no CUDA device is visible here)")
    if device == "cpu":
        threads = os.environ.get(THREADS_ENV, "1")
        if not threads.isdigit() or int(threads) < 1:
            raise ToolawareError(f"{THREADS_ENV}: got {threads!r}; allowed: an integer >= 1")
        torch.set_num_threads(int(threads))
    return device


def make_world(
    workcell: Workcell,
    num_envs: int,
    device: str,
    seed: int,
    mode: float | None = None,
    training: bool = False,
    near_points: bool = False,
) -> Any:
    """The batched world for policy training (``training``: with static obstacles across the EE path,
    :func:`toolaware_core.world.training_world_config`) and evaluation (random scenes, the Table II
    protocol); labels off (not needed here); ``near_points``: each frame also keeps the measured obstacle
    returns next to the robot (:mod:`toolaware_core.perception.near_points`, default constants)."""
    from toolaware_core.perception.near_points import NearPointsConfig
    from toolaware_core.world import BatchedWorld, WorldConfig, training_world_config

    near = NearPointsConfig() if near_points else None
    cfg = (
        training_world_config(labels=False, near_points=near)
        if training
        else WorldConfig(labels=False, near_points=near)
    )
    return BatchedWorld(workcell, num_envs, device=device, seed=seed, mode=mode, config=cfg)


def policy_config(
    smoke: bool,
    budget_minutes: float,
    num_envs: int | None = None,
    seed: int = 0,
    cost_limits: tuple[float, float, float, float] | None = None,
    **overrides: Any,
) -> P3OConfig:
    """The P3O preset (smoke or full) with the given budget (``cost_limits``: per-tick rates in
    ``COST_NAMES`` order, default the preset's; ``overrides``: other P3OConfig fields, None = preset)."""
    cfg = (
        P3OConfig.smoke(budget_minutes=budget_minutes) if smoke else P3OConfig(budget_minutes=budget_minutes)
    )
    changes: dict[str, Any] = {"seed": seed}
    changes.update({k: v for k, v in overrides.items() if v is not None})
    if cost_limits is not None:
        changes["cost_limits"] = tuple(float(c) for c in cost_limits)
    if num_envs is not None:
        # keep num_steps * num_envs divisible by the minibatch count
        changes["num_envs"] = int(num_envs)
    return dataclasses.replace(cfg, **changes)


def train_policy_phase(
    workcell: Workcell,
    bundle: Any,
    cfg: P3OConfig,
    run_dir: Path,
    device: str,
    *,
    resume: bool = True,
    max_iterations: int | None = None,
    progress_span: tuple[float, float] = (0.0, 1.0),
    init_section: dict[str, Any] | None = None,
) -> TrainResult:
    """P3O on the batched world with the bundle's perception frozen (``init_section``: a policy
    section to fine-tune when no checkpoint is resumed, see :func:`train_policy`)."""
    # the world keeps the near points where the teacher or the frozen perception's critic reads them
    near = cfg.teacher.near_points or reads_near_points(bundle.perception)
    world = make_world(workcell, cfg.num_envs, device, cfg.seed + 17, training=True, near_points=near)
    perception = PerceptionMemory(bundle.perception.to(device), cfg.num_envs, workcell.grid_shape, device)
    return train_policy(
        world, perception, workcell, cfg, run_dir, device=device, resume=resume,
        max_iterations=max_iterations, progress_span=progress_span, init_section=init_section,
    )  # fmt: skip


def evaluate_bundle(
    workcell: Workcell,
    bundle: Any,
    episodes: int,
    device: str,
    *,
    controllers: tuple[str, ...] = CONTROLLERS,
    max_envs: int = 4096,
    show_progress: bool = True,
    switch_threshold: float | None = None,
    teacher_clearance: float | None = None,
    teacher_near_target: tuple[float, float] | None = None,
    teacher_approach: tuple[float, float] | None = None,
    teacher_detour: bool = False,
    guard_cost: float = 0.0,
    guard_hold_s: float = 0.0,
    near_points: bool = False,
) -> dict[str, Any]:
    """Table II metrics of a bundle with a policy (see :func:`toolaware_core.policy.evaluate.evaluate`);
    ``switch_threshold``: the critic threshold of ``ours`` (default the workcell's); ``teacher_clearance``:
    the teachers' body d0 (default :class:`TeacherConfig`'s); ``teacher_near_target``: (near_target_m,
    clearance_near_m) of the teachers (default: one d0 everywhere); ``teacher_approach``:
    (approach_tau_s, approach_floor_m), the teachers' and the guard's velocity damper (default: the
    strict rule); ``teacher_detour``: the teachers go around (:attr:`TeacherConfig.detour`);
    ``guard_cost``: the ``guarded``
    switch's cost threshold; ``guard_hold_s``: how long its guard stays on once fired [s];
    ``near_points``: the perceived teacher and the guard also see the measured obstacle points next to
    the robot (:func:`make_world`); the world keeps them anyway where the bundle's critic reads them."""
    policy = load_policy(bundle, device)
    model = bundle.perception.to(device)
    sec = bundle.policy or {}
    p3o = sec.get("config", {})
    cfg = EvalConfig(
        episodes=episodes,
        max_envs=max_envs,
        switch_threshold=float(
            workcell.control.critic_threshold if switch_threshold is None else switch_threshold
        ),
        ik_iterations=int(p3o.get("ik_iterations", 3)),
        guard_cost=guard_cost,
        guard_hold_s=guard_hold_s,
    )
    teacher: dict[str, Any] = {}
    if teacher_clearance is not None:
        teacher["clearance_m"] = teacher_clearance
    if teacher_near_target is not None:
        teacher.update(near_target_m=teacher_near_target[0], clearance_near_m=teacher_near_target[1])
    if teacher_approach is not None:
        teacher.update(approach_tau_s=teacher_approach[0], approach_floor_m=teacher_approach[1])
    if teacher_detour:
        teacher["detour"] = True
    if teacher:
        cfg = dataclasses.replace(cfg, teacher=dataclasses.replace(cfg.teacher, **teacher))
    t0 = time.perf_counter()
    res = evaluate(
        lambda n, seed, mode: make_world(
            workcell, n, device, seed, mode, near_points=near_points or reads_near_points(model)
        ),
        workcell, cfg, policy=policy,
        make_perception=lambda n: PerceptionMemory(model, n, workcell.grid_shape, device),
        controllers=controllers, show_progress=show_progress,
    )  # fmt: skip
    res["eval_wall_s"] = time.perf_counter() - t0
    res["device"] = device
    res["switch_threshold"] = cfg.switch_threshold
    return res


def report_markdown(workcell: Workcell, report: dict[str, Any]) -> str:
    """A short human-readable report of a run."""
    ev = report["evaluation"]
    lines = [
        f"# Training report: {workcell.name}",
        "",
        f"- workcell hash `{report['workcell_hash']}`, device `{report['device']}`, created {report['created']}",
        f"- perception: {report['perception'].get('iterations', '?')} iterations, "
        f"{report['perception'].get('elapsed_s', float('nan')):.0f} s",
        f"- policy: {report['policy']['iterations']} P3O iterations, {report['policy']['env_steps']:,} env steps, "
        f"{report['policy']['wall_s']:.0f} s",
        f"- evaluation: {ev['protective']['episodes']:.0f} Protective and {ev['engage']['episodes']:.0f} Engage "
        "episodes of 10 s, the same for every controller (paper's Table II protocol)",
        "",
        "| controller | Protective succ. % | coll. % | tool viol. % | Engage succ. % | coll. % |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    rows = [("ours (switch)", ev)] + [(k, ev[k]) for k in ("rl_only", "ik_only", "random") if k in ev]
    for name, m in rows:
        p, e = m["protective"], m["engage"]
        lines.append(
            f"| {name} | {p['success']:.1f} | {p['collision']:.2f} | {p['tool_violation']:.2f} "
            f"| {e['success']:.1f} | {e['collision']:.2f} |"
        )
    lines += ["", "Paper (Table II, ours): Protective 67.3 / 0.42 / 1.31, Engage 82.5 / 0.82.", ""]
    return "\n".join(lines)


def new_run_dir(runs_dir: Path, workcell_path: Path) -> Path:
    """``runs/<UTC time>-<workcell stem>`` (or the job manager's directory when run as a job)."""
    jd = job_dir()
    if jd is not None:
        return jd
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    return runs_dir / f"{stamp}-{workcell_path.stem}"


def train_everything(
    workcell_path: str | Path,
    cfg: PipelineConfig,
    *,
    run_dir: Path | None = None,
    runs_dir: str | Path = "runs",
    command: str = "",
) -> dict[str, Any]:
    """Run the whole pipeline for one workcell; returns the report dict (also written to report.json)."""
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.perception.config import PerceptionTrainConfig
    from toolaware_core.perception.train import BUNDLE_NAME, train_perception

    t_start = time.perf_counter()
    wc_path = Path(workcell_path)
    wc = load_workcell(wc_path)
    device = resolve_device(cfg.device)
    run_dir = Path(run_dir) if run_dir is not None else new_run_dir(Path(runs_dir), wc_path)
    run_dir.mkdir(parents=True, exist_ok=True)
    if device == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    budget_s = cfg.budget_minutes * 60.0
    print(f"run directory: {run_dir}", flush=True)

    # 1. perception ------------------------------------------------------------------------------
    per_min = cfg.budget_minutes * cfg.perception_share
    pcfg = (
        PerceptionTrainConfig.smoke(budget_minutes=per_min)
        if cfg.smoke
        else PerceptionTrainConfig(budget_minutes=per_min)
    )
    pcfg = dataclasses.replace(pcfg, seed=cfg.seed)
    emit_progress(0.0, eta_s=budget_s, message="perception")
    per_dir = run_dir / "perception"
    per_bundle = per_dir / BUNDLE_NAME
    if cfg.perception_bundle:
        per_bundle = Path(cfg.perception_bundle)
        per_summary: dict[str, Any] = {"from_bundle": str(per_bundle)}
    elif per_bundle.is_file():
        per_summary = {"resumed_from": str(per_bundle)}
    else:
        per_summary = train_perception(wc, per_dir, config=pcfg, device=device, resume=True, command=command)
    bundle = ModelBundle.load(per_bundle, wc, device=device)

    # 2. policy ----------------------------------------------------------------------------------
    elapsed_min = (time.perf_counter() - t_start) / 60.0
    pol_min = max(0.05, cfg.budget_minutes - elapsed_min - cfg.evaluation_minutes)
    p3o = policy_config(cfg.smoke, pol_min, cfg.policy_envs, cfg.seed)
    frac0 = min(0.95, elapsed_min / cfg.budget_minutes)
    frac1 = min(0.98, frac0 + pol_min / cfg.budget_minutes)
    res = train_policy_phase(
        wc,
        bundle,
        p3o,
        run_dir / "policy",
        device,
        max_iterations=cfg.policy_iterations,
        progress_span=(frac0, frac1),
    )
    train_info = {
        "iterations": res.iterations,
        "env_steps": res.env_steps,
        "wall_s": res.wall_s,
        "device": device,
    }
    bundle = bundle.with_policy(policy_section(res.policy, p3o, train_info))

    # 3. evaluation ------------------------------------------------------------------------------
    emit_progress(frac1, eta_s=cfg.evaluation_minutes * 60.0, message="evaluation")
    episodes = min(cfg.eval_episodes, 16) if cfg.smoke else cfg.eval_episodes
    controllers = CONTROLLERS + (("random",) if cfg.smoke else ())
    ev = evaluate_bundle(wc, bundle, episodes, device, controllers=controllers)

    # 4. bundle and report -----------------------------------------------------------------------
    flat = flatten_metrics({k: ev[k] for k in ev if isinstance(ev[k], dict)})
    bundle.policy["metrics"] = flat  # type: ignore[index]
    bundle.metrics = {**bundle.metrics, **{f"policy.{k}": v for k, v in flat.items() if math.isfinite(v)}}
    bundle.command = command or bundle.command
    bundle.extra = {**bundle.extra, "policy_train": train_info}
    bundle_path = bundle.save(run_dir / "bundle.pt")
    if cfg.out:
        bundle.save(cfg.out)
    report = {
        "workcell": str(wc_path),
        "workcell_hash": workcell_hash(wc),
        "device": device,
        "created": _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat(),
        "command": command,
        "smoke": cfg.smoke,
        "budget_minutes": cfg.budget_minutes,
        "wall_s": time.perf_counter() - t_start,
        "perception": plain_json(per_summary),
        "policy": {**train_info, "final": res.metrics},
        "evaluation": ev,
        "bundle": str(bundle_path),
        "bundle_copy": cfg.out,
    }
    (run_dir / "report.json").write_text(json.dumps(plain_json(report), indent=2, allow_nan=False))
    (run_dir / "report.md").write_text(report_markdown(wc, report))
    for name, kind in (("bundle.pt", "bundle"), ("report.json", "report"), ("report.md", "report")):
        emit_artifact(run_dir / name if job_dir() is None else name, kind)
    emit_progress(1.0, eta_s=0.0, metrics=_headline(ev), message="done")
    return report


def _headline(ev: dict[str, Any]) -> dict[str, float]:
    out = {}
    for mode in ("protective", "engage"):
        for k in REPORT_KEYS:
            v = ev.get(mode, {}).get(k)
            if isinstance(v, float) and math.isfinite(v):
                out[f"{mode}_{k}"] = v
    return out


def plain_json(x: Any) -> Any:
    """JSON-friendly copy (tensors and paths to numbers and strings, NaN to None)."""
    if isinstance(x, dict):
        return {str(k): plain_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain_json(v) for v in x]
    if isinstance(x, torch.Tensor):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None  # strict JSON: NaN (e.g. no successful episode to time) becomes null
    if isinstance(x, (int, float, str, bool)) or x is None:
        return x
    return str(x)


def main(argv: list[str] | None = None) -> int:
    """``python -m toolaware_core.jobs.train_pipeline`` (same options as ``toolaware train``)."""
    p = argparse.ArgumentParser(
        prog="python -m toolaware_core.jobs.train_pipeline", description=__doc__.splitlines()[0]
    )
    add_pipeline_arguments(p)
    args = p.parse_args(argv)
    report = run_from_args(
        args, "python -m toolaware_core.jobs.train_pipeline " + shlex.join(argv or sys.argv[1:])
    )
    print(json.dumps(_headline(report["evaluation"]), indent=2))
    return 0


def run_from_args(args: argparse.Namespace, command: str) -> dict[str, Any]:
    """Build the config from parsed options and run the pipeline."""
    budget = args.budget_minutes if args.budget_minutes is not None else (7.5 if args.smoke else 20.0)
    cfg = PipelineConfig(
        budget_minutes=budget,
        eval_episodes=args.episodes,
        smoke=args.smoke,
        device=args.device,
        seed=args.seed,
        policy_envs=args.policy_envs,
        # measured on the shared 2-core CPU: the smoke evaluation (4 controllers, 32 episodes) takes ~2.5 min
        evaluation_minutes=args.eval_minutes
        if args.eval_minutes is not None
        else (2.5 if args.smoke else 1.5),
        perception_share=0.27 if args.smoke else 0.3,
        perception_bundle=args.perception_bundle,
        out=args.out,
        policy_iterations=args.max_iterations,
    )
    return train_everything(
        args.workcell,
        cfg,
        run_dir=Path(args.run_dir) if args.run_dir else None,
        runs_dir=args.runs_dir,
        command=command,
    )


if __name__ == "__main__":
    sys.exit(main())
