"""``toolaware sim``: run a scenario headless in the MuJoCo live simulation and print a summary."""

from __future__ import annotations

import argparse
import json

COMMAND = ("sim",)
HELP = "run a scenario in the MuJoCo simulation with a controller (ours|ik|apf|mppi) and print a summary"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument(
        "--scenario",
        default="dynamic_0.2",
        help="free | dynamic_static | dynamic_0.2 | dynamic_0.4 | detour_engage | detour_protective | pick_place",
    )
    p.add_argument(
        "--controller",
        default="ours",
        help="registered controller: ours | ours-guard | ours-guard-near | ik | apf | mppi ...",
    )
    p.add_argument(
        "--bundle", default=None, help="model bundle for 'ours' (default: models/<workcell>.pt if present)"
    )
    p.add_argument("--seed", type=int, default=0, help="scenario seed (first seed with --trials)")
    p.add_argument("--trials", type=int, default=1, help="number of trials (seeds seed, seed+1, ...)")
    p.add_argument(
        "--max-steps", type=int, default=None, help="stop each trial after this many control ticks"
    )
    p.add_argument("--realtime", action="store_true", help="pace to the wall clock (default: lock-step)")
    p.add_argument("--record", default=None, help="write the trajectory of the (first) trial to this .npz")
    p.add_argument(
        "--camera-decimation",
        type=int,
        default=None,
        help="render every k-th camera pixel (default: 1 in lock-step, 4 with --realtime)",
    )
    p.add_argument("--camera-backend", default="mujoco", choices=["mujoco", "warp"], help="ray caster")
    p.add_argument("--json", action="store_true", help="print one JSON object only")


def _controller_options(args: argparse.Namespace) -> tuple[dict[str, object], str | None]:
    from pathlib import Path

    from toolaware_core.workcell.summary import REPO_ROOT

    if not args.controller.startswith("ours"):  # the controllers that take a bundle
        return {}, None
    if args.bundle:
        return {"bundle": args.bundle}, args.bundle
    default = REPO_ROOT / "models" / f"{Path(args.workcell).stem}.pt"
    if default.is_file():
        return {"bundle": str(default)}, str(default)
    return {}, "untrained"


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import sys

    from tqdm import tqdm

    from toolaware_core.errors import ToolawareError
    from toolaware_core.sim.loop import run_trial
    from toolaware_core.sim.scenarios import make_scenario
    from toolaware_core.workcell import load_workcell

    wc = load_workcell(args.workcell)
    if args.trials < 1:
        raise ToolawareError(f"--trials: got {args.trials}; allowed: >= 1")
    make_scenario(args.scenario, wc, args.seed)  # clear error for a bad name before anything starts
    opts, bundle = _controller_options(args)
    if bundle == "untrained" and not args.json:
        print(
            "note: no trained bundle found; 'ours' runs an untrained model (plumbing only)", file=sys.stderr
        )
    if args.realtime:
        return _run_realtime(args, wc, opts)
    results = []
    bar = tqdm(
        range(args.trials), desc=f"{args.scenario} / {args.controller}", unit="trial", disable=args.json
    )
    for k in bar:
        r = run_trial(
            wc,
            args.scenario,
            args.controller,
            seed=args.seed + k,
            max_steps=args.max_steps,
            record_path=args.record if k == 0 else None,
            controller_options=opts,
            camera_decimation=args.camera_decimation or 1,
            camera_backend=args.camera_backend,
        )
        results.append(r)
        bar.set_postfix(success=sum(x.success for x in results), collision=sum(x.collision for x in results))
    n = len(results)
    summary = {
        "workcell": wc.name,
        "scenario": args.scenario,
        "controller": args.controller,
        "bundle": bundle,
        "mode": "lockstep",
        "trials": n,
        "success_rate": sum(r.success for r in results) / n,
        "collision_rate": sum(r.collision for r in results) / n,
        "results": [dataclasses.asdict(r) for r in results],
        "record": args.record,
    }
    print(json.dumps(summary, indent=2, default=float))
    return 0


def _run_realtime(args: argparse.Namespace, wc: object, opts: dict[str, object]) -> int:
    import time

    from toolaware_core.sim.live import LiveSim, LiveSimConfig

    cfg = LiveSimConfig(
        controller=args.controller,
        controller_options=opts,
        scenario=args.scenario,
        seed=args.seed,
        realtime=True,
        camera_backend=args.camera_backend,
        camera_decimation=args.camera_decimation,
        record_path=args.record,
        stop_at_end=True,
        max_ticks=args.max_steps,
    )
    sim = LiveSim(wc, cfg)  # type: ignore[arg-type]
    sim.start()
    while sim.running:
        time.sleep(0.05)
    sim.stop()
    if sim.error is not None:
        raise sim.error
    s = sim.snapshot()
    res = sim.loop.result(args.controller)
    out = {
        "workcell": sim.workcell.name,
        "scenario": args.scenario,
        "controller": args.controller,
        "mode": "realtime",
        "outcome": res.outcome,
        "success": res.success,
        "collision": res.collision,
        "steps": res.steps,
        "time_s": res.time_s,
        "rtf": None if s is None else s.rtf,
        "min_clearance": res.min_clearance,
        "final_pos_err": res.final_pos_err,
        "timing_p50_ms": res.timing_p50_ms,
        "record": args.record,
    }
    print(json.dumps(out, indent=2, default=float))
    return 0
