"""``toolaware eval policy``: the paper's Table II protocol in the batched world (prints JSON)."""

from __future__ import annotations

import argparse
import json

COMMAND = ("eval", "policy")
HELP = "success, collision and tool-violation rates (percent) of ours / rl_only / ik_only, both modes"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument(
        "--bundle", default=None, help="bundle with perception and policy (default models/<workcell>.pt)"
    )
    p.add_argument(
        "--perception-from",
        default=None,
        metavar="B2",
        help="run the bundle's policy on the perception of bundle B2 (its decoder, memory rule and critics; "
        "B2's encoder must equal the bundle's, as after train perception --heads-only or --critic-only)",
    )
    p.add_argument("--episodes", type=int, default=200, help="episodes per mode (10 s each)")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"), help="evaluation device")
    p.add_argument("--max-envs", type=int, default=4096, help="parallel environments per chunk")
    p.add_argument("--random", action="store_true", help="also evaluate uniformly random residuals")
    p.add_argument(
        "--teacher",
        action="store_true",
        help="also evaluate the privileged sampling teacher of policy training (ground truth)",
    )
    p.add_argument(
        "--perceived-teacher",
        action="store_true",
        help="also evaluate the sampling teacher on the perception's predicted cells (no ground truth)",
    )
    p.add_argument(
        "--teacher-clearance",
        type=float,
        default=None,
        metavar="M",
        help="the body clearance d0 of --teacher and --perceived-teacher [m] (default 0.05)",
    )
    p.add_argument(
        "--teacher-near-target",
        default=None,
        metavar="R[,D]",
        help="within R of the target the teachers' body d0 falls linearly to D at the target [m] (D default "
        "0.03; default: one d0 everywhere)",
    )
    p.add_argument(
        "--teacher-approach",
        default=None,
        metavar="TAU[,FLOOR]",
        help="the teachers' (and --guarded's check's) velocity-damper rule: at look-ahead h a capsule may "
        "come as close as FLOOR + (min(d0, now) - FLOOR) exp(-h / TAU) [s, m] (FLOOR default 0.02; "
        "default: never closer than now within d0)",
    )
    p.add_argument(
        "--teacher-detour",
        action="store_true",
        help="the teachers go around: where the nominal IK step is penalized they take the safe candidate "
        "that brings the flange nearest its target (--guarded's check, the nominal step's cost, is the same)",
    )
    p.add_argument(
        "--near-points",
        action="store_true",
        help="--perceived-teacher and --guarded also see the measured obstacle returns next to the robot "
        "(robot points removed with the robot model), inside the cells' 5.5 cm shell",
    )
    p.add_argument(
        "--gt-switch",
        action="store_true",
        help="also evaluate ours with a ground-truth switch (the policy acts within 5 cm of an obstacle "
        "or 0.5 s of contact): the outcome a perfect critic of that kind would give with this policy",
    )
    p.add_argument(
        "--guarded",
        action="store_true",
        help="also evaluate ours with a guarded switch: the policy acts also where the perceived teacher's "
        "check of the nominal IK step fails (its d0: --teacher-clearance, --teacher-near-target; the runtime "
        "guard's are --teacher-clearance 0.1 --teacher-near-target 0.15,0.03)",
    )
    p.add_argument(
        "--guard-cost",
        type=float,
        default=0.0,
        metavar="C",
        help="--guarded: the nominal step's teacher cost above which the policy acts (default 0: any "
        "clearance penalty)",
    )
    p.add_argument(
        "--guard-hold",
        type=float,
        default=0.0,
        metavar="S",
        help="--guarded: once fired, the guard stays on this long [s] (default 0)",
    )
    p.add_argument(
        "--only",
        default=None,
        metavar="NAMES",
        help="evaluate only these controllers, comma-separated, the first at the top level of the JSON "
        "(ours, rl_only, ik_only, gt_switch, guarded, teacher, perceived_teacher, random; default: ours, "
        "rl_only, ik_only and the ones the flags above add)",
    )
    p.add_argument(
        "--switch-threshold",
        type=float,
        default=None,
        help="critic threshold of ours, in (0, 1] (default: the workcell's control.critic_threshold)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (the default output)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from app.commands.train_policy import parse_approach, parse_near_target
    from toolaware_core.errors import ToolawareError
    from toolaware_core.jobs.train_pipeline import evaluate_bundle, plain_json, resolve_device
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.policy.evaluate import CONTROLLERS, DIAGNOSTIC_CONTROLLERS
    from toolaware_core.workcell import load_workcell

    thr = args.switch_threshold
    if thr is not None and not 0.0 < thr <= 1.0:
        raise ToolawareError(f"--switch-threshold: got {thr}; allowed: a value in (0, 1]")
    if args.episodes < 1:
        raise ToolawareError(f"--episodes: got {args.episodes}; allowed: an integer >= 1")
    only: tuple[str, ...] | None = None
    if args.only is not None:
        only = tuple(c.strip() for c in args.only.split(",") if c.strip())
        allowed = CONTROLLERS + DIAGNOSTIC_CONTROLLERS
        bad = [c for c in only if c not in allowed]
        if not only or bad or len(set(only)) != len(only):
            raise ToolawareError(
                f"--only: got {args.only!r}; allowed: distinct names, comma-separated, from {', '.join(allowed)}"
            )
    wc_path = Path(args.workcell)
    wc = load_workcell(wc_path)
    device = resolve_device(args.device)
    bundle = ModelBundle.load(
        Path(args.bundle) if args.bundle else Path("models") / f"{wc_path.stem}.pt", wc, device
    )
    if args.perception_from:
        bundle = bundle.with_perception_of(ModelBundle.load(Path(args.perception_from), wc, device))
    ctrls = (
        CONTROLLERS
        + (("gt_switch",) if args.gt_switch else ())
        + (("guarded",) if args.guarded else ())
        + (("teacher",) if args.teacher else ())
        + (("perceived_teacher",) if args.perceived_teacher else ())
        + (("random",) if args.random else ())
    )
    if only is not None:
        ctrls = only
    if not args.guard_cost >= 0.0:
        raise ToolawareError(f"--guard-cost: got {args.guard_cost}; allowed: a cost >= 0")
    if not args.guard_hold >= 0.0:
        raise ToolawareError(f"--guard-hold: got {args.guard_hold}; allowed: a time >= 0 [s]")
    d0 = args.teacher_clearance
    if d0 is not None and not 0.0 < d0 < 1.0:
        raise ToolawareError(f"--teacher-clearance: got {d0}; allowed: a clearance in (0, 1) [m]")
    res = evaluate_bundle(
        wc, bundle, args.episodes, device, controllers=ctrls, max_envs=args.max_envs, switch_threshold=thr,
        teacher_clearance=d0, teacher_near_target=parse_near_target(args.teacher_near_target),
        teacher_approach=parse_approach(args.teacher_approach), teacher_detour=args.teacher_detour,
        guard_cost=args.guard_cost,
        guard_hold_s=args.guard_hold, near_points=args.near_points,
    )  # fmt: skip
    print(json.dumps(plain_json(res), indent=2, allow_nan=False))
    return 0
