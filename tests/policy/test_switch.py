"""Batched IK refinement, the critic switch and rate limits against independent references."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from toolaware_core.policy.switch import critic_value, refine_ik, so3_log, switch_command
from toolaware_core.robot import BatchedKinematics, load_chain
from toolaware_core.workcell import Workcell


@pytest.fixture(scope="module")
def kin64(workcell: Workcell) -> tuple[BatchedKinematics, torch.Tensor, torch.Tensor]:
    chain = load_chain(workcell)
    kin = BatchedKinematics(chain, dtype=torch.float64)
    return kin, torch.as_tensor(chain.q_lower), torch.as_tensor(chain.q_upper)


def test_so3_log_matches_scipy() -> None:
    rots = Rotation.random(64, random_state=1)
    extra = Rotation.from_rotvec([[np.pi - 1e-4, 0, 0], [0, 1e-9, 0], [0, 0, 0]])
    R = np.concatenate([rots.as_matrix(), extra.as_matrix()])
    ref = Rotation.from_matrix(R).as_rotvec()
    out = so3_log(torch.as_tensor(R)).numpy()
    np.testing.assert_allclose(out, ref, atol=1e-6)


def test_refine_ik_reaches_fk_targets(kin64: tuple[BatchedKinematics, torch.Tensor, torch.Tensor]) -> None:
    kin, lo, hi = kin64
    g = torch.Generator().manual_seed(0)
    q_true = lo * 0.5 + (hi - lo) * 0.5 * torch.rand(32, kin.nq, generator=g, dtype=torch.float64)
    q_true[:, 2] = -1.2 - 0.6 * torch.rand(
        32, generator=g, dtype=torch.float64
    )  # away from the elbow singularity
    T_target = kin.frame_transforms(q_true)[:, 0]
    seed = q_true + 0.05 * torch.randn(32, kin.nq, generator=g, dtype=torch.float64)
    q = refine_ik(kin, seed, T_target, lo, hi, iterations=6)
    T = kin.frame_transforms(q)[:, 0]
    pos_err = (T[:, :3, 3] - T_target[:, :3, 3]).norm(dim=-1)
    rot_err = so3_log(T_target[:, :3, :3] @ T[:, :3, :3].transpose(1, 2)).norm(dim=-1)
    assert pos_err.max().item() < 1e-5  # 0.01 mm
    assert rot_err.max().item() < 1e-5


def test_critic_value_by_mode() -> None:
    vb, vt = torch.tensor([0.2, 0.2, 0.9]), torch.tensor([0.9, 0.9, 0.1])
    mode = torch.tensor([0.0, 1.0, 1.0])  # engage, protective, protective
    assert critic_value(vb, vt, mode).tolist() == pytest.approx([0.2, 0.9, 0.9])


def test_switch_uses_ik_only_below_threshold(
    kin64: tuple[BatchedKinematics, torch.Tensor, torch.Tensor],
) -> None:
    kin, lo, hi = kin64
    q = torch.tensor([[0.0, 0.0, -1.5708, 0.0, -1.5708, 0.0]] * 2, dtype=torch.float64)
    q_goal = q + 0.3
    T_target = kin.frame_transforms(q_goal)[:, 0]
    residual = torch.full_like(q, 0.01)
    step = torch.full((kin.nq,), 0.05, dtype=torch.float64)
    q_des, use_ik = switch_command(
        kin,
        q,
        residual,
        T_target,
        torch.tensor([0.1, 0.95]),
        0.8,
        lo,
        hi,
        step,
        max_ee_step=10.0,
        ik_iterations=5,
    )
    assert use_ik.tolist() == [True, False]
    torch.testing.assert_close(q_des[1], q[1] + 0.01)  # RL branch: q + a
    dq = q_des[0] - q[0]
    assert dq.abs().max().item() == pytest.approx(0.05)  # rate-limited to the joint step
    # direction of the IK step is toward the IK solution (every joint moves +, as q_goal = q + 0.3)
    assert torch.all(dq > 0)
    # EE-speed cap: a tiny max_ee_step shrinks the step
    q_slow, _ = switch_command(
        kin, q, residual, T_target, torch.tensor([0.1, 0.1]), 0.8, lo, hi, step, max_ee_step=1e-3
    )
    T0 = kin.frame_transforms(q)[:, 0]
    T1 = kin.frame_transforms(q_slow)[:, 0]
    assert (T1[:, :3, 3] - T0[:, :3, 3]).norm(dim=-1).max().item() < 1.2e-3
