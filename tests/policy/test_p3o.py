"""P3O loss, kappa schedule and KL against hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Normal, kl_divergence

from toolaware_core.policy.config import P3OConfig, PolicyConfigError
from toolaware_core.policy.p3o import (
    gaussian_kl,
    imitation_loss,
    kappa_schedule,
    p3o_policy_loss,
    teacher_departure,
)


def _batch() -> dict[str, torch.Tensor]:
    # ratio r = [1.5, 0.9] (clip 0.2 -> [1.2, 0.9])
    return dict(
        new_logp=torch.tensor([math.log(1.5), math.log(0.9)]),
        old_logp=torch.zeros(2),
        advantages=torch.tensor([1.0, -2.0]),
        cost_advantages=torch.tensor([[2.0, -1.0], [1.0, 0.5]]),
        j_costs=torch.tensor([1.0, 2.0]),
        cost_limits=torch.tensor([3.0, 0.0]),
        kappa=torch.tensor([2.0, 3.0]),
    )


def test_p3o_loss_unnormalized_by_hand() -> None:
    t = p3o_policy_loss(**_batch(), clip=0.2, gamma=0.9, normalize_advantages=False)
    # reward: min(rA, clip(r)A) = min([1.5, -1.8], [1.2, -1.8]) = [1.2, -1.8]; L_R = -mean = 0.3
    assert t.reward_surrogate.item() == pytest.approx(0.3)
    # cost 0: max([3.0, 0.9], [2.4, 0.9]) -> mean 1.95; cost 1: max([-1.5, 0.45], [-1.2, 0.45]) -> -0.375
    assert t.cost_surrogates.tolist() == pytest.approx([1.95, -0.375])
    # (1 - gamma)(J - d) = 0.1 * [-2, 2] = [-0.2, 0.2]
    # penalties: 2 * relu(1.75) = 3.5; 3 * relu(-0.175) = 0
    assert t.cost_penalties.tolist() == pytest.approx([3.5, 0.0])
    assert t.total.item() == pytest.approx(3.8)
    assert t.clip_fraction.item() == pytest.approx(0.5)


def test_p3o_loss_normalized_by_hand() -> None:
    t = p3o_policy_loss(**_batch(), clip=0.2, gamma=0.9, normalize_advantages=True)
    # A -> [1, -1]; A_C0 [2, 1] -> [1, -1]; A_C1 [-1, 0.5] -> [-1, 1] (population std)
    # L_R = -mean(min([1.5, -0.9], [1.2, -0.9])) = -0.15
    assert t.reward_surrogate.item() == pytest.approx(-0.15, abs=1e-6)
    # L_C0 = mean(max([1.5, -0.9], [1.2, -0.9])) = 0.3; L_C1 = mean(max([-1.5, 0.9], [-1.2, 0.9])) = -0.15
    assert t.cost_surrogates.tolist() == pytest.approx([0.3, -0.15], abs=1e-6)
    # 2 * relu(0.3 - 0.2) = 0.2; 3 * relu(-0.15 + 0.2) = 0.15
    assert t.cost_penalties.tolist() == pytest.approx([0.2, 0.15], abs=1e-6)
    assert t.total.item() == pytest.approx(0.2, abs=1e-6)


def test_p3o_penalty_gradient_only_when_violated() -> None:
    b = _batch()
    new_logp = b.pop("new_logp").clone().requires_grad_(True)
    b["kappa"] = torch.tensor([0.0, 3.0])  # only the satisfied cost 1 is weighted
    t = p3o_policy_loss(new_logp=new_logp, **b, clip=0.2, gamma=0.9, normalize_advantages=False)
    t.cost_penalties.sum().backward()
    assert new_logp.grad is not None and torch.all(new_logp.grad == 0)


def test_kappa_schedule() -> None:
    cfg = P3OConfig(
        num_envs=4, num_steps=2, num_minibatches=1, kappa_init=1.0, kappa_growth=1.5, kappa_max=3.0
    )
    assert [kappa_schedule(k, cfg)[0].item() for k in range(4)] == pytest.approx([1.0, 1.5, 2.25, 3.0])
    assert kappa_schedule(2, cfg).shape == (4,)


def test_gaussian_kl_matches_torch() -> None:
    g = torch.Generator().manual_seed(0)
    mu0, mu1 = torch.randn(5, 3, generator=g), torch.randn(5, 3, generator=g)
    s0, s1 = torch.rand(5, 3, generator=g) + 0.2, torch.rand(5, 3, generator=g) + 0.2
    ref = kl_divergence(Normal(mu0, s0), Normal(mu1, s1)).sum(-1).mean()
    assert gaussian_kl(mu0, s0, mu1, s1).item() == pytest.approx(ref.item(), rel=1e-5)


def test_config_errors_name_the_field() -> None:
    with pytest.raises(PolicyConfigError, match="gamma"):
        P3OConfig(gamma=1.5)
    with pytest.raises(PolicyConfigError, match="num_minibatches"):
        P3OConfig(num_envs=3, num_steps=1, num_minibatches=2)
    with pytest.raises(PolicyConfigError, match="imitation_evasion_weight"):
        P3OConfig(imitation_evasion_weight=float("nan"))
    cfg = P3OConfig.smoke()
    assert P3OConfig.from_dict(cfg.to_dict()) == cfg


def test_imitation_loss_weighted_by_hand() -> None:
    mean = torch.tensor([[1.0, 0.0], [0.0, 0.0], [0.5, 0.5]])
    target = torch.tensor([[0.0, 0.0], [0.0, 2.0], [0.5, 0.5]])
    # squared errors summed over the action: 1, 4, 0
    assert float(imitation_loss(mean, target, torch.ones(3))) == pytest.approx(5.0 / 3.0)
    # weights 1, 11, 1: (1 + 44 + 0) / 13
    assert float(imitation_loss(mean, target, torch.tensor([1.0, 11.0, 1.0]))) == pytest.approx(45.0 / 13.0)


def test_teacher_departure_flags_changed_steps_only() -> None:
    u_ik = torch.tensor([[0.2, -0.1], [0.2, -0.1], [1.0, 1.0]])
    u_t = torch.tensor([[0.2, -0.1], [0.2, 0.3], [1.0, 1.0 - 5e-5]])
    assert teacher_departure(u_t, u_ik).tolist() == [False, True, False]
