"""``toolaware bench control``: controller latency per stage (CPU, CUDA), memory, free-space tracking error."""

from __future__ import annotations

import argparse
import json

COMMAND = ("bench", "control")
HELP = "per-stage latency of the tool-aware controller on a 640x480 cloud (cpu, cuda), memory, tracking error"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument(
        "--bundle",
        default=None,
        help="model bundle (default: models/<workcell>.pt if present, else untrained)",
    )
    p.add_argument("--ticks", type=int, default=300, help="timed controller steps per device")
    p.add_argument("--no-cuda", action="store_true", help="skip the CUDA run even if a GPU is present")
    p.add_argument("--no-extras", action="store_true", help="skip the voxelizer/camera backend comparison")
    p.add_argument("--smoke", action="store_true", help="tiny run (20 ticks, no extras) for tests")
    p.add_argument("--json", action="store_true", help="print one JSON object (the default output)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from toolaware_core.control.bench import bench_control
    from toolaware_core.workcell import load_workcell
    from toolaware_core.workcell.summary import REPO_ROOT

    wc = load_workcell(args.workcell)
    bundle = None
    path = args.bundle or REPO_ROOT / "models" / f"{Path(args.workcell).stem}.pt"
    if args.bundle or Path(path).is_file():
        from toolaware_core.perception.bundle import ModelBundle

        bundle = ModelBundle.load(path, wc)
    ticks = 20 if args.smoke else args.ticks
    res = bench_control(
        wc,
        ticks,
        bundle,
        cuda=False if args.no_cuda else None,
        extras=not (args.smoke or args.no_extras),
        smoke=args.smoke,
    )
    res["bundle_path"] = str(path) if bundle is not None else None
    print(json.dumps(res, indent=2))
    return 0
