"""``toolaware bench world``."""

from __future__ import annotations

import argparse
import json

COMMAND = ("bench", "world")
HELP = "batched training world throughput (env-steps/s with and without camera), rays, memory"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--envs", type=int, default=128, help="number of environments N")
    p.add_argument("--steps", type=int, default=40, help="timed steps per measurement")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1: best on a shared CPU; 0: torch default)",
    )
    p.add_argument("--seed", type=int, default=0, help="world seed")
    p.add_argument(
        "--check", action="store_true", help="also compare the device against the CPU (same state)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (the default output)")


def run(args: argparse.Namespace) -> int:
    import torch

    from toolaware_core.errors import ToolawareError
    from toolaware_core.workcell import load_workcell
    from toolaware_core.world.bench import bench_world, device_agreement

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.envs < 1:
        raise ToolawareError(f"--envs: got {args.envs}; allowed: an integer >= 1")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise ToolawareError(f"--device: got {args.device!r}; allowed: 'cpu' (no CUDA device here)")
    wc = load_workcell(args.workcell)
    res = bench_world(wc, device=args.device, envs=args.envs, steps=args.steps, seed=args.seed)
    if args.check:
        res["agreement_with_cpu"] = device_agreement(wc, device=args.device)
    print(json.dumps(res, indent=2))
    return 0
