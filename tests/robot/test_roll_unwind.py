"""Wrist-roll unwinding: by hand, numpy against torch, and the IKs that use it turning the long way round."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from toolaware_core.policy.switch import refine_ik, so3_log
from toolaware_core.robot import BatchedKinematics, load_chain
from toolaware_core.robot.roll_unwind import TWO_PI, unwind_roll, unwind_roll_np
from toolaware_core.workcell import Workcell
from toolaware_core.world.nominal_ik import diff_ik_step_batched

Z = np.array([0.0, 0.0, 1.0])


def test_unwind_by_hand() -> None:
    # limits +-3.75, margin 0.02: the short way from 3.7 by +0.3 ends at 4.0 > 3.73; 4.0 - 2 pi = -2.28 is inside
    w = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(unwind_roll_np(w, Z, 3.7, -3.75, 3.75, 0.02), [0.1, -0.2, 0.3 - TWO_PI])
    # the mirror case at the lower limit
    np.testing.assert_allclose(unwind_roll_np(-w, Z, -3.7, -3.75, 3.75, 0.02), [-0.1, 0.2, -0.3 + TWO_PI])
    # within the range (3.7 - 0.3), or past the limit by less than tol: unchanged
    np.testing.assert_array_equal(unwind_roll_np(-w, Z, 3.7, -3.75, 3.75, 0.02), -w)
    np.testing.assert_array_equal(
        unwind_roll_np(np.array([0, 0, 0.0305]), Z, 3.7, -3.75, 3.75, 0.02), [0, 0, 0.0305]
    )
    # a range under 2 pi (+-3.05): unwound only where the other way ends inside it
    np.testing.assert_allclose(
        unwind_roll_np(w, Z, 3.0, -3.05, 3.05, 0.02), [0.1, -0.2, 0.3 - TWO_PI]
    )  # -2.98
    w_small = np.array([0.0, 0.0, 0.1])  # 3.1 and 3.1 - 2 pi = -3.18 both outside: unchanged
    np.testing.assert_array_equal(unwind_roll_np(w_small, Z, 3.0, -3.05, 3.05, 0.02), w_small)
    # only the component about the axis changes (axis x here)
    x = np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(
        unwind_roll_np(w, x, 3.7, -3.75, 3.75), [0.1 - TWO_PI, -0.2, 0.3]
    )  # 3.8 > 3.75


def test_unwind_torch_matches_numpy() -> None:
    rng = np.random.default_rng(0)
    w = rng.uniform(-math.pi, math.pi, size=(200, 3)) / math.sqrt(3)
    axis = rng.normal(size=(200, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    q_last = rng.uniform(-3.75, 3.75, size=200)
    got = unwind_roll(torch.tensor(w), torch.tensor(axis), torch.tensor(q_last), -3.75, 3.75, 0.02).numpy()
    ref = np.array([unwind_roll_np(w[i], axis[i], q_last[i], -3.75, 3.75, 0.02) for i in range(200)])
    np.testing.assert_allclose(got, ref, atol=1e-12)
    assert (np.abs(got - w).max(axis=1) > 1).sum() > 10  # some were unwound


def _blocked_case(
    workcell: Workcell,
) -> tuple[BatchedKinematics, torch.Tensor, torch.Tensor, torch.Tensor, float]:
    """q6 at 3.6 (limit 3.75) and a target 0.6 rad further in roll: the short way is blocked by the limit,
    the long way ends at 3.6 + 0.6 - 2 pi = -2.08."""
    chain = load_chain(workcell)
    assert chain.q_upper[-1] - chain.q_lower[-1] > TWO_PI
    kin = BatchedKinematics(chain, dtype=torch.float64)
    q0 = np.array(chain.q_home, float)
    q0[-1] = 3.6
    qt = q0.copy()
    qt[-1] = 3.6 + 0.6 - TWO_PI
    T_target = torch.as_tensor(chain.link_pose(qt, chain.ee_frame))[None]
    return kin, torch.as_tensor(q0)[None], T_target, torch.as_tensor(chain.q_lower), float(qt[-1])


def test_nominal_ik_turns_the_long_way_round_a_limit(workcell: Workcell) -> None:
    kin, q, T_target, lo, q6_goal = _blocked_case(workcell)
    chain = load_chain(workcell)
    hi, vmax = torch.as_tensor(chain.q_upper), torch.as_tensor(chain.dq_max)
    for _ in range(400):  # 8 s at 50 Hz
        q = diff_ik_step_batched(kin, q, T_target, 0.02, lo, hi, vmax)
    T = kin.frame_transforms(q)[:, 0]
    assert float((T[0, :3, 3] - T_target[0, :3, 3]).norm()) < 1e-3
    assert float(so3_log(T_target[:, :3, :3] @ T[:, :3, :3].transpose(1, 2)).norm()) < math.radians(0.5)
    assert float(q[0, -1]) == pytest.approx(q6_goal, abs=0.01)


def test_batched_nominal_ik_unwinding_matches_reference(workcell: Workcell) -> None:
    ik = pytest.importorskip("toolaware_core.control.ik")
    from toolaware_core.robot import load_robot

    kin, q, T_target, lo, _ = _blocked_case(workcell)
    robot = load_robot(workcell)
    ch = robot.chain
    hi, vmax = torch.as_tensor(ch.q_upper), torch.as_tensor(ch.dq_max)
    got = diff_ik_step_batched(kin, q, T_target, 0.02, lo, hi, vmax).numpy()[0]
    ref = ik.diff_ik_step(robot, q.numpy()[0], T_target.numpy()[0], 0.02)
    np.testing.assert_allclose(got, ref, atol=1e-9)
    assert got[-1] < q.numpy()[0, -1]  # it turns away from the limit


def test_refine_ik_turns_the_long_way_round_a_limit(workcell: Workcell) -> None:
    kin, q, T_target, lo, q6_goal = _blocked_case(workcell)
    hi = torch.as_tensor(load_chain(workcell).q_upper)
    out = refine_ik(kin, q, T_target, lo, hi, iterations=40)
    assert float(out[0, -1]) == pytest.approx(q6_goal, abs=1e-4)


def test_runtime_iks_turn_the_long_way_round_a_limit(workcell: Workcell) -> None:
    """The runtime's iterative IKs (pinocchio's and the numpy chain's) from the blocked case."""
    from toolaware_core.control.kin_backend import ChainKinematics

    _, q, T_target, _, q6_goal = _blocked_case(workcell)
    q_chain, ok, _ = ChainKinematics(load_chain(workcell)).ik(T_target.numpy()[0], q.numpy()[0])
    assert ok and q_chain[-1] == pytest.approx(q6_goal, abs=1e-4)
    ik = pytest.importorskip("toolaware_core.control.ik")
    from toolaware_core.robot import load_robot

    res = ik.solve_ik(load_robot(workcell), T_target.numpy()[0], q.numpy()[0], max_iters=60)
    assert res.success and res.q[-1] == pytest.approx(q6_goal, abs=1e-4)
