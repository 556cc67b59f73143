"""``toolaware workcell validate FILE``."""

from __future__ import annotations

import argparse

COMMAND = ("workcell", "validate")
HELP = "check a workcell YAML file (and that its robot loads); exit 0 if valid"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="workcell YAML file")


def run(args: argparse.Namespace) -> int:
    from toolaware_core.robot import load_robot
    from toolaware_core.workcell import load_workcell

    wc = load_workcell(args.file)
    load_robot(wc)
    print(f"ok: {args.file} ({wc.name}, grid {wc.grid_shape})")
    return 0
