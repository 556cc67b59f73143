"""``toolaware workcell show FILE``."""

from __future__ import annotations

import argparse

COMMAND = ("workcell", "show")
HELP = "print a readable summary of a workcell (grid shape, robot, cameras, ranges)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("file", nargs="?", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")


def run(args: argparse.Namespace) -> int:
    from toolaware_core.robot import load_robot
    from toolaware_core.workcell import load_workcell, workcell_hash
    from toolaware_core.workcell.summary import summarize

    wc = load_workcell(args.file)
    robot = load_robot(wc)
    print(summarize(wc))
    print(f"joints     {robot.nq}: {', '.join(robot.joint_names)}; {len(robot.capsules)} collision capsules")
    print(f"hash       {workcell_hash(wc)}")
    return 0
