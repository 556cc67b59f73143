"""``toolaware world snapshot``."""

from __future__ import annotations

import argparse

COMMAND = ("world", "snapshot")
HELP = "write a PNG of one training scene: point cloud, input voxels, label voxels"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument("--out", default="runs/world_snapshot", help="output folder")
    p.add_argument("--seed", type=int, default=0, help="world seed")
    p.add_argument(
        "--env", type=int, default=None, help="which environment to draw (default: most obstacles)"
    )
    p.add_argument("--steps", type=int, default=0, help="nominal-controller ticks before the picture")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from toolaware_core.errors import ToolawareError
    from toolaware_core.workcell import load_workcell
    from toolaware_core.world.snapshot import world_snapshot

    if (args.env is not None and args.env < 0) or args.steps < 0:
        raise ToolawareError(f"--env/--steps: got {args.env}/{args.steps}; allowed: integers >= 0")
    path = world_snapshot(
        load_workcell(args.workcell), Path(args.out), seed=args.seed, env=args.env, steps=args.steps
    )
    print(path)
    return 0
