"""``toolaware demo``: the headless demo of the main job.

Loads the workcell and its shipped model bundle, then runs the live MuJoCo loop (lock-step, simulated
depth camera) on a few of the paper's scenarios with the tool-aware controller and prints, per
scenario, the outcome, the branch counts of the critic switch and the per-stage latency.
The studio (``toolaware studio``) shows the same loop in a browser.
"""

from __future__ import annotations

import argparse

COMMAND = ("demo",)
HELP = "headless demo: the live MuJoCo loop with the shipped model on the paper's scenarios"

DEFAULT_SCENARIOS = ("free", "detour_engage", "dynamic_0.2")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument(
        "--scenario",
        action="append",
        default=None,
        help=f"scenario to run (repeatable; default: {', '.join(DEFAULT_SCENARIOS)})",
    )
    p.add_argument("--max-steps", type=int, default=None, help="stop each scenario after this many ticks")
    p.add_argument("--seed", type=int, default=0, help="scenario seed")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from toolaware_core.sim.loop import run_trial
    from toolaware_core.sim.scenarios import make_scenario
    from toolaware_core.workcell import load_workcell
    from toolaware_core.workcell.summary import REPO_ROOT, summarize

    wc = load_workcell(args.workcell)
    scenarios = args.scenario or list(DEFAULT_SCENARIOS)
    for s in scenarios:
        make_scenario(s, wc, args.seed)  # a clear error for a bad name before anything runs
    bundle = REPO_ROOT / "models" / f"{Path(args.workcell).stem}.pt"
    opts = {"bundle": str(bundle)} if bundle.is_file() else {}
    print(summarize(wc))
    print(f"model      {bundle if opts else 'untrained (no shipped bundle for this workcell)'}\n")
    rows = []
    for s in tqdm(scenarios, desc="scenarios", unit="scenario"):
        rows.append(
            run_trial(wc, s, "ours", seed=args.seed, max_steps=args.max_steps, controller_options=opts)
        )
    head = f"{'scenario':<18} {'outcome':<10} {'ticks':>5} {'final err mm':>12} {'min clear m':>11}"
    print(f"\n{head}  branches (ik/rl/hold)   p50 total ms")
    for r in rows:
        b = r.branch_counts
        br = f"{b.get('ik', 0)}/{b.get('rl', 0)}/{b.get('hold', 0)}"
        total = r.timing_p50_ms.get("total_ms", float("nan"))
        print(
            f"{r.scenario:<18} {r.outcome:<10} {r.steps:>5} {r.final_pos_err * 1e3:>12.3f}"
            f" {r.min_clearance:>11.3f}  {br:<22} {total:>6.2f}"
        )
    return 0
