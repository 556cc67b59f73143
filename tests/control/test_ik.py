"""Iterative IK refinement and the nominal differential IK."""

from __future__ import annotations

import numpy as np
import pytest

from toolaware_core.control.ik import DiffIKConfig, diff_ik_step, solve_ik
from toolaware_core.errors import KinematicsError
from toolaware_core.geometry.transforms import rotation_angle
from toolaware_core.robot import RobotModel


def test_refinement_reaches_targets_to_10_microns(robot: RobotModel) -> None:
    rng = np.random.default_rng(0)
    for _ in range(100):
        q = rng.uniform(robot.q_lower * 0.9, robot.q_upper * 0.9)
        T = robot.fk(q)
        res = solve_ik(robot, T, q + rng.uniform(-0.1, 0.1, robot.nq))
        got = robot.fk(res.q)
        assert res.success
        assert np.linalg.norm(got[:3, 3] - T[:3, 3]) < 1e-5
        assert np.degrees(rotation_angle(got[:3, :3], T[:3, :3])) < 0.01
        assert np.all(res.q >= robot.q_lower) and np.all(res.q <= robot.q_upper)


def test_refinement_rejects_nan(robot: RobotModel) -> None:
    T = robot.fk(robot.q_home)
    T[0, 3] = np.nan
    with pytest.raises(KinematicsError):
        solve_ik(robot, T, robot.q_home)


def test_unreachable_target_reports_failure(robot: RobotModel) -> None:
    T = robot.fk(robot.q_home)
    T[:3, 3] = [3.0, 0.0, 0.5]
    res = solve_ik(robot, T, robot.q_home)
    assert not res.success and res.pos_err > 1.0


def test_diff_ik_converges_and_respects_speed_limits(robot: RobotModel) -> None:
    cfg = DiffIKConfig()
    dt = 0.02
    q_goal = robot.q_home + np.array([0.3, 0.2, -0.2, 0.1, 0.3, 0.2])
    T = robot.fk(q_goal)
    q = robot.q_home.copy()
    p_prev = robot.fk(q)[:3, 3]
    for _ in range(300):
        q_new = diff_ik_step(robot, q, T, dt, cfg)
        dq = (q_new - q) / dt
        assert np.all(np.abs(dq) <= cfg.joint_speed_fraction * robot.dq_max + 1e-9)
        p = robot.fk(q_new)[:3, 3]
        assert np.linalg.norm(p - p_prev) / dt <= cfg.ee_speed * 1.05  # linearization slack
        q, p_prev = q_new, p
    assert np.linalg.norm(robot.fk(q)[:3, 3] - T[:3, 3]) < 1e-3


def test_diff_ik_stays_inside_position_limits(robot: RobotModel) -> None:
    q = robot.q_upper - 0.01
    T = robot.fk(robot.q_home)
    q_new = diff_ik_step(robot, q, T, 0.02)
    assert np.all(q_new <= robot.q_upper) and np.all(q_new >= robot.q_lower)
