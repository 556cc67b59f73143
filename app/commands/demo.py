"""``toolaware demo``: a headless demo of whatever of the product exists.

Today it loads the workcell, drives the robot with the nominal differential IK at the control
rate to targets drawn from the workcell's ranges, refines each with the iterative IK, and prints
the tracking errors.
"""

from __future__ import annotations

import argparse

COMMAND = ("demo",)
HELP = "headless demo on the default workcell (IK tracking of random targets)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument("--targets", type=int, default=5, help="number of targets to visit")
    p.add_argument("--seed", type=int, default=0, help="random seed for the targets")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from toolaware_core.control.ik import DiffIKConfig, diff_ik_step, solve_ik
    from toolaware_core.geometry.transforms import make_transform, rotation_angle
    from toolaware_core.robot import load_robot
    from toolaware_core.workcell import load_workcell
    from toolaware_core.workcell.summary import summarize

    wc = load_workcell(args.workcell)
    robot = load_robot(wc)
    print(summarize(wc))
    rng = np.random.default_rng(args.seed)
    q = robot.q_home.copy()
    cfg = DiffIKConfig(ee_speed=wc.limits.ee_speed, joint_speed_fraction=wc.limits.joint_speed_fraction)
    t = wc.targets
    print(f"\n{'target (base frame, m)':<28} {'ticks':>5} {'diff-IK err mm':>15} {'refined err mm':>15}")
    for _ in range(args.targets):
        p = rng.uniform(t.position_min, t.position_max)
        rpy = rng.uniform(t.rpy_min, t.rpy_max)
        T = make_transform(p, rpy)
        ticks = 0
        for ticks in range(1, int(4 * wc.control.rate_hz) + 1):  # noqa: B007 (used after the loop)
            q = diff_ik_step(robot, q, T, wc.dt, cfg)
            if np.linalg.norm(robot.fk(q)[:3, 3] - p) < 1e-3:
                break
        err_diff = np.linalg.norm(robot.fk(q)[:3, 3] - p) * 1e3
        res = solve_ik(robot, T, q)
        T_got = robot.fk(res.q)
        err_ref = np.linalg.norm(T_got[:3, 3] - p) * 1e3
        if res.success:
            q = res.q
        label = "(" + ", ".join(f"{v:.2f}" for v in p) + ")"
        note = (
            ""
            if res.success
            else f"  not reached (rot err {np.degrees(rotation_angle(T_got[:3, :3], T[:3, :3])):.1f} deg)"
        )
        print(f"{label:<28} {ticks:>5} {err_diff:>15.4f} {err_ref:>15.6f}{note}")
    return 0
