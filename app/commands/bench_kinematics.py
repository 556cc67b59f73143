"""``toolaware bench kinematics``."""

from __future__ import annotations

import argparse
import json

COMMAND = ("bench", "kinematics")
HELP = "batched FK throughput and agreement with pinocchio; IK refinement latency and accuracy"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument("--ik-targets", type=int, default=300, help="number of random IK targets")
    p.add_argument("--json", action="store_true", help="print one JSON object (the default output)")


def run(args: argparse.Namespace) -> int:
    from toolaware_core.eval.kinematics_bench import bench_kinematics
    from toolaware_core.workcell import load_workcell

    print(json.dumps(bench_kinematics(load_workcell(args.workcell), n_ik=args.ik_targets), indent=2))
    return 0
