"""``toolaware bench perception``."""

from __future__ import annotations

import argparse
import json

COMMAND = ("bench", "perception")
HELP = "batch-1 CPU latency of the perception model (one thread, the frozen graph), bundles interleaved"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument(
        "--bundle",
        action="append",
        default=None,
        metavar="B",
        help="a model bundle; repeat to compare several, timed in turns (default: models/<workcell>.pt)",
    )
    p.add_argument(
        "--repeats", type=int, default=1000, help="timed calls per round and bundle (default 1000)"
    )
    p.add_argument("--rounds", type=int, default=3, help="rounds over the bundles (default 3)")
    p.add_argument(
        "--torch-kinematics",
        action="store_true",
        help="also time each bundle with the self distance's kinematics in torch ops instead of one warp launch",
    )
    p.add_argument(
        "--jit-runtime",
        action="store_true",
        help="also time each bundle's frozen graph in the TorchScript interpreter instead of the Static Runtime",
    )
    p.add_argument(
        "--held-out-scene",
        action="store_true",
        help="also time each bundle on a tick of a busy held-out scene instead of the metric's random input",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (the default output)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from toolaware_core.errors import ToolawareError
    from toolaware_core.eval.perception_bench import bench_perception
    from toolaware_core.workcell import load_workcell

    if args.repeats < 1:
        raise ToolawareError(f"--repeats: got {args.repeats}; allowed: an integer >= 1")
    if args.rounds < 1:
        raise ToolawareError(f"--rounds: got {args.rounds}; allowed: an integer >= 1")
    wc_path = Path(args.workcell)
    paths = [Path(b) for b in args.bundle] if args.bundle else [Path("models") / f"{wc_path.stem}.pt"]
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        raise ToolawareError(f"--bundle: {', '.join(missing)} does not exist; allowed: model bundle files")
    res = bench_perception(
        load_workcell(wc_path),
        paths,
        repeats=args.repeats,
        rounds=args.rounds,
        torch_kinematics=args.torch_kinematics,
        jit_runtime=args.jit_runtime,
        held_out_scene=args.held_out_scene,
    )
    print(json.dumps(res, indent=2))
    return 0
