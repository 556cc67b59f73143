"""``toolaware train policy``: P3O for a workcell with a trained (frozen) perception bundle."""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Callable

COMMAND = ("train", "policy")
HELP = "train the evasion policy (P3O) on the batched world with the bundle's perception frozen"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument(
        "--bundle", default=None, help="bundle with trained perception (default models/<workcell>.pt)"
    )
    p.add_argument(
        "--out", default=None, help="bundle to write with the policy (default <run-dir>/bundle.pt)"
    )
    p.add_argument(
        "--run-dir", default=None, help="checkpoint and TensorBoard folder (default runs/policy-<workcell>)"
    )
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"), help="training device")
    p.add_argument("--budget-minutes", type=float, default=None, help="wall-clock budget of this call [min]")
    p.add_argument(
        "--max-iterations", type=int, default=None, help="total P3O iterations to reach (resumes count)"
    )
    p.add_argument("--envs", type=int, default=None, help="parallel environments (default: preset)")
    p.add_argument("--smoke", action="store_true", help="small CPU preset")
    p.add_argument("--no-resume", action="store_true", help="start over even if a checkpoint exists")
    p.add_argument(
        "--init-from",
        default=None,
        help="fine-tune the policy of this bundle (same workcell and latent) when no checkpoint is resumed",
    )
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument(
        "--cost-limits",
        default=None,
        metavar="C,T,E,J",
        help="allowed cost rate per tick of collision, tool violation, EE speed, joint speed (default: preset)",
    )
    p.add_argument(
        "--imitation",
        default=None,
        choices=("nominal", "teacher"),
        help="imitation target: the nominal IK, or the privileged sampling teacher (default: preset, nominal)",
    )
    p.add_argument(
        "--imitation-coef", type=float, default=None, help="weight of the imitation term (default: preset)"
    )
    p.add_argument(
        "--evasion-weight",
        type=float,
        default=None,
        help="with --imitation teacher: extra imitation weight on the ticks where the teacher leaves the IK "
        "step (default: preset, 0)",
    )
    p.add_argument(
        "--rollout-guard",
        type=float,
        default=None,
        metavar="C",
        help="with --distill and --imitation teacher: the rollouts run the guarded switch (the IK branch "
        "where the teacher's cost of the nominal step is at most C, the student elsewhere), as eval policy "
        "--guarded does (default: the student acts on every tick)",
    )
    p.add_argument(
        "--rollout-switch",
        action="store_true",
        help="the rollouts run ours' critic switch (the IK refinement where the frozen critic's V is under "
        "the switch threshold, the policy's action elsewhere) and the policy terms of the loss count only "
        "the ticks where the policy acted (default: the policy acts on every tick)",
    )
    p.add_argument(
        "--no-stagger",
        action="store_true",
        help="start every env's first episode together with the full time limit (default: the first "
        "episodes are cut to random lengths, so the envs' resets spread over the episode)",
    )
    p.add_argument(
        "--policy-inputs",
        default=None,
        metavar="NAMES",
        help="optional policy inputs, comma-separated from ik_step,clearance,closing, or 'none' (default: "
        "those of --init-from's policy, else ik_step,clearance; with --init-from, inputs it lacks start "
        "with zero weights)",
    )
    p.add_argument(
        "--teacher-clearance",
        type=float,
        default=None,
        metavar="M",
        help="with --imitation teacher: the body clearance d0 within which the teacher does not close in [m] "
        "(default: preset, 0.05)",
    )
    p.add_argument(
        "--teacher-fixed-candidates",
        action="store_true",
        help="with --imitation teacher: one fixed set of candidate steps, so the teacher's step is a function "
        "of the state (default: fresh candidates every tick)",
    )
    p.add_argument(
        "--teacher-softmin",
        type=float,
        default=None,
        metavar="T",
        help="with --imitation teacher: where the nominal IK step is not the cheapest candidate, the "
        "softmin-weighted mean of the candidates at temperature T instead of the cheapest one",
    )
    p.add_argument(
        "--teacher-scene",
        choices=("world", "perceived"),
        default=None,
        help="with --imitation teacher: the teacher's clearances from the world's ground truth (default) or "
        "from the frozen perception's predicted cells (a teacher the student can follow from its inputs)",
    )
    p.add_argument(
        "--teacher-closing-tau",
        default=None,
        metavar="S",
        help="with --teacher-scene perceived: averaging time of the perceived closing speeds [s], or 'none' "
        "for a static scene (default: preset, 0.5)",
    )
    p.add_argument(
        "--teacher-near-target",
        default=None,
        metavar="R[,D]",
        help="with --imitation teacher: within R of the target the body d0 falls linearly to D at the target "
        "[m] (D default 0.03; default: one d0 everywhere)",
    )
    p.add_argument(
        "--teacher-approach",
        default=None,
        metavar="TAU[,FLOOR]",
        help="with --imitation teacher: the velocity-damper rule instead of 'never close in within d0': at "
        "look-ahead h a capsule may come as close as FLOOR + (min(d0, now) - FLOOR) exp(-h / TAU) [s, m] "
        "(FLOOR default 0.02; default: the strict rule)",
    )
    p.add_argument(
        "--teacher-detour",
        action="store_true",
        help="with --imitation teacher: where the nominal IK step is penalized, the teacher takes the safe "
        "candidate that brings the flange nearest its target (goes around) instead of the one nearest the "
        "nominal step (most often holding still)",
    )
    p.add_argument(
        "--teacher-near-points",
        action="store_true",
        help="with --teacher-scene perceived: the teacher also sees the measured obstacle returns next to the "
        "robot (robot points removed with the robot model), inside the cells' 5.5 cm shell",
    )
    p.add_argument(
        "--distill",
        action="store_true",
        help="pure distillation: the P3O policy terms off, the imitation weight held, a fixed learning rate "
        "(use with --imitation teacher)",
    )


def parse_cost_limits(text: str | None) -> tuple[float, float, float, float] | None:
    """``"C,T,E,J"`` -> four per-tick rates (None: the preset's); a clear error otherwise."""
    from toolaware_core.policy.config import COST_NAMES, PolicyConfigError

    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != len(COST_NAMES) or any(not 0.0 <= v < float("inf") for v in vals):
        raise PolicyConfigError(
            "--cost-limits",
            text,
            f"{len(COST_NAMES)} finite rates >= 0, comma-separated, for {', '.join(COST_NAMES)}",
        )
    return (vals[0], vals[1], vals[2], vals[3])


def _parse_pair(
    text: str, second: float, ok: Callable[[float, float], bool], flag: str, allowed: str
) -> tuple[float, float]:
    """``"A[,B]"`` -> (A, B) (B default ``second``) where ``ok(A, B)``; otherwise a clear error naming
    ``flag`` and what is ``allowed``."""
    from toolaware_core.errors import ToolawareError

    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) == 1:
        vals.append(second)
    if len(vals) != 2 or not ok(vals[0], vals[1]):
        raise ToolawareError(f"{flag}: got {text!r}; allowed: {allowed}")
    return vals[0], vals[1]


def parse_near_target(text: str | None) -> tuple[float, float] | None:
    """``"R[,D]"`` -> (near_target_m, clearance_near_m) (D default 0.03; None: not given); a clear error
    otherwise."""
    if text is None:
        return None
    return _parse_pair(
        text, 0.03, lambda r, d: 0.0 < r < 1.0 and 0.0 < d < 1.0, "--teacher-near-target",
        "R or R,D, distances in (0, 1) [m]",
    )  # fmt: skip


def parse_approach(text: str | None) -> tuple[float, float] | None:
    """``"TAU[,FLOOR]"`` -> (approach_tau_s, approach_floor_m) of the teacher's velocity damper (FLOOR
    default 0.02; None: not given); a clear error otherwise."""
    if text is None:
        return None
    return _parse_pair(
        text, 0.02, lambda tau, floor: 0.0 < tau < 60.0 and 0.0 <= floor < 1.0, "--teacher-approach",
        "TAU or TAU,FLOOR, a time in (0, 60) [s] and a clearance in [0, 1) [m] below the teacher's d0",
    )  # fmt: skip


def parse_policy_inputs(text: str | None) -> tuple[str, ...] | None:
    """``"ik_step,clearance,closing"`` / ``"none"`` -> input names (None: not given); a clear error otherwise."""
    from toolaware_core.policy.inputs import check_inputs

    if text is None:
        return None
    if text.strip().lower() == "none":
        return ()
    return check_inputs([n.strip() for n in text.split(",") if n.strip()])


def run(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from toolaware_core.errors import ToolawareError
    from toolaware_core.jobs.progress import emit_artifact
    from toolaware_core.jobs.train_pipeline import policy_config, resolve_device, train_policy_phase
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.policy.bundle_io import policy_section
    from toolaware_core.workcell import load_workcell

    wc_path = Path(args.workcell)
    wc = load_workcell(wc_path)
    device = resolve_device(args.device)
    bundle_path = Path(args.bundle) if args.bundle else Path("models") / f"{wc_path.stem}.pt"
    bundle = ModelBundle.load(bundle_path, wc, device=device)
    run_dir = Path(args.run_dir) if args.run_dir else Path("runs") / f"policy-{wc_path.stem}"
    budget = args.budget_minutes if args.budget_minutes is not None else (4.0 if args.smoke else 8.0)
    cfg = policy_config(
        args.smoke,
        budget,
        args.envs,
        args.seed,
        parse_cost_limits(args.cost_limits),
        imitation_target=args.imitation,
        imitation_coef=args.imitation_coef,
        imitation_evasion_weight=args.evasion_weight,
        rl_loss_weight=0.0 if args.distill else None,
        desired_kl=0.0 if args.distill else None,  # a fixed learning rate: the KL rule is P3O's trust region
    )
    init = None
    if args.init_from:
        init = ModelBundle.load(Path(args.init_from), wc).policy
        if not init:
            raise ToolawareError(
                f"--init-from: {args.init_from} has no policy; allowed: a bundle with a trained policy"
            )
    inputs = parse_policy_inputs(args.policy_inputs)
    if inputs is None and init is not None:
        inputs = tuple(init.get("hparams", {}).get("inputs", ()))
    changes: dict[str, object] = {}
    if inputs is not None:
        changes["policy_inputs"] = inputs
    teacher = cfg.teacher
    if args.teacher_clearance is not None:
        teacher = dataclasses.replace(teacher, clearance_m=float(args.teacher_clearance))
    if args.teacher_fixed_candidates:
        teacher = dataclasses.replace(teacher, fixed_candidates=True)
    if args.teacher_softmin is not None:
        teacher = dataclasses.replace(teacher, softmin_temperature=float(args.teacher_softmin))
    if args.teacher_scene is not None:
        teacher = dataclasses.replace(teacher, scene=args.teacher_scene)
    if args.teacher_closing_tau is not None:
        tau = args.teacher_closing_tau.strip().lower()
        try:
            tau_v = None if tau == "none" else float(tau)
        except ValueError:
            raise ToolawareError(
                f"--teacher-closing-tau: got {args.teacher_closing_tau!r}; allowed: a time > 0 [s] or 'none'"
            ) from None
        teacher = dataclasses.replace(teacher, closing_tau_s=tau_v)
    near = parse_near_target(args.teacher_near_target)
    if near is not None:
        teacher = dataclasses.replace(teacher, near_target_m=near[0], clearance_near_m=near[1])
    approach = parse_approach(args.teacher_approach)
    if approach is not None:
        teacher = dataclasses.replace(teacher, approach_tau_s=approach[0], approach_floor_m=approach[1])
    if args.teacher_detour:
        teacher = dataclasses.replace(teacher, detour=True)
    if args.teacher_near_points:
        teacher = dataclasses.replace(teacher, near_points=True)
    if teacher != cfg.teacher:
        changes["teacher"] = teacher
    if args.rollout_guard is not None:
        changes["rollout_guard_cost"] = float(args.rollout_guard)
    if args.rollout_switch:
        changes["rollout_switch"] = True
    if args.no_stagger:
        changes["stagger_episodes"] = False
    cfg = dataclasses.replace(cfg, **changes)  # type: ignore[arg-type]
    res = train_policy_phase(
        wc, bundle, cfg, run_dir, device, resume=not args.no_resume, max_iterations=args.max_iterations,
        init_section=init,
    )  # fmt: skip
    info = {"iterations": res.iterations, "env_steps": res.env_steps, "wall_s": res.wall_s, "device": device}
    out = bundle.with_policy(policy_section(res.policy, cfg, info))
    out.command = "toolaware " + shlex.join(sys.argv[1:])
    out.extra = {**out.extra, "policy_train": info}
    path = out.save(Path(args.out) if args.out else run_dir / "bundle.pt")
    emit_artifact(path, "bundle")
    print(
        f"policy: {res.iterations} iterations, {res.env_steps:,} env steps, {res.wall_s:.0f} s on {device}; bundle {path}"
    )
    return 0
