"""The joint servo keeps its limits; the batched nominal diff-IK and log6 agree with pinocchio."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from toolaware_core.world.config import ServoConfig
from toolaware_core.world.dynamics import JointServo
from toolaware_core.world.nominal_ik import NominalIKConfig, diff_ik_step_batched, log6


def test_servo_limits_and_no_overshoot() -> None:
    dq_max = torch.tensor([1.0, 2.0])
    servo = JointServo(torch.tensor([-3.0, -3.0]), torch.tensor([3.0, 3.0]), dq_max, 0.02, ServoConfig(0.1))
    q, dq = torch.zeros(1, 2), torch.zeros(1, 2)
    target = torch.tensor([[1.0, -0.5]])
    err_prev = (target - q).abs()
    for _ in range(200):
        q_new, dq_new = servo.step(q, dq, target)
        assert bool(((dq_new.abs() - dq_max) <= 1e-6).all())
        assert bool((((dq_new - dq).abs()) <= servo.a_max * 0.02 + 1e-6).all())
        err = (target - q_new).abs()
        assert bool((err <= err_prev + 1e-7).all())  # monotone approach, never past the target
        assert bool(((target - q_new) * (target - torch.zeros(1, 2)) >= -1e-7).all())
        q, dq, err_prev = q_new, dq_new, err
    torch.testing.assert_close(q, target, atol=1e-6, rtol=0)
    torch.testing.assert_close(dq, torch.zeros(1, 2), atol=1e-5, rtol=0)


def test_servo_stops_at_position_limits() -> None:
    servo = JointServo(torch.tensor([-1.0]), torch.tensor([1.0]), torch.tensor([5.0]), 0.02)
    q, dq = servo.step(torch.tensor([[0.99]]), torch.tensor([[5.0]]), torch.tensor([[3.0]]))
    assert float(q) == 1.0 and float(dq) == 0.0


def test_default_ik_config_matches_the_reference() -> None:
    ik = pytest.importorskip("toolaware_core.control.ik")
    ref = ik.DiffIKConfig()
    ours = NominalIKConfig()
    for name in ("gain", "damping", "ee_speed", "ee_ang_speed", "joint_speed_fraction", "limit_margin"):
        assert getattr(ref, name) == getattr(ours, name)


def test_log6_matches_pinocchio() -> None:
    pin = pytest.importorskip("pinocchio")
    rng = np.random.default_rng(0)
    Ts = [pin.SE3.Random() for _ in range(40)]
    for angle in (np.pi - 1e-3, np.pi - 1e-5, 1e-6, 0.0):  # near pi and near zero
        axis = rng.normal(size=3)
        Ts.append(pin.SE3(pin.exp3(axis / np.linalg.norm(axis) * angle), rng.normal(size=3)))
    got = log6(torch.tensor(np.array([T.homogeneous for T in Ts]))).numpy()
    ref = np.array([pin.log6(T).vector for T in Ts])
    np.testing.assert_allclose(got, ref, atol=1e-6)


def test_batched_diff_ik_matches_reference(workcell) -> None:  # type: ignore[no-untyped-def]
    ik = pytest.importorskip("toolaware_core.control.ik")
    from toolaware_core.robot import BatchedKinematics, load_robot

    robot = load_robot(workcell)
    kin = BatchedKinematics(robot.chain, dtype=torch.float64)
    rng = np.random.default_rng(3)
    qs = robot.chain.q_home + rng.uniform(-0.6, 0.6, size=(30, robot.nq))
    targets = []
    for q in qs:
        qt = q + rng.uniform(-0.5, 0.5, size=robot.nq)
        targets.append(robot.chain.link_pose(qt, robot.chain.ee_frame))
    T = torch.tensor(np.array(targets))
    ch = robot.chain
    lo, hi, vmax = (torch.tensor(x) for x in (ch.q_lower, ch.q_upper, ch.dq_max))
    got = diff_ik_step_batched(kin, torch.tensor(qs), T, 0.02, lo, hi, vmax).numpy()
    ref = np.array([ik.diff_ik_step(robot, q, Tt, 0.02) for q, Tt in zip(qs, targets)])
    np.testing.assert_allclose(got, ref, atol=1e-9)
