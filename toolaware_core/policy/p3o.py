"""P3O: penalized proximal policy optimization (Zhang et al. 2022) for the four CMDP costs.

The policy loss minimized on a batch is::

    L(theta) = L_R^CLIP(theta) + sum_i kappa_i * ReLU( L_Ci^CLIP(theta) + (1 - gamma) * (J_Ci - d_i) )

with the reward surrogate ``L_R^CLIP = -mean(min(r A, clip(r, 1-eps, 1+eps) A))`` (PPO), the pessimistic cost
surrogate ``L_Ci^CLIP = mean(max(r A_Ci, clip(r, 1-eps, 1+eps) A_Ci))``, ``r = pi_theta(a|s) / pi_old(a|s)``,
advantages normalized per batch and per cost (mean 0, std 1), ``J_Ci`` the current discounted cost
estimate (the batch mean of the cost critic's targets) and ``d_i`` the limit in the same units
(an allowed cost rate per tick divided by ``1 - gamma``). ``kappa_i`` follows a geometric schedule.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.distributions import Normal

from toolaware_core.policy.config import P3OConfig


def kappa_schedule(iteration: int, cfg: P3OConfig, num_costs: int = 4) -> torch.Tensor:
    """Penalty weights (C,) at an iteration: kappa_i(k) = min(kappa_max, kappa_init * kappa_growth ** k)."""
    k = min(cfg.kappa_max, cfg.kappa_init * cfg.kappa_growth ** max(0, iteration))
    return torch.full((num_costs,), float(k))


def normalize(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Per-column standardization over the batch dimension 0: (x - mean) / (std + eps)."""
    return (x - x.mean(0)) / (x.std(0, unbiased=False) + eps)


@dataclass
class P3OLossTerms:
    """The parts of the P3O policy loss of one batch (scalars)."""

    total: torch.Tensor
    """L_R^CLIP + sum_i kappa_i ReLU(...)."""
    reward_surrogate: torch.Tensor
    """L_R^CLIP (to minimize)."""
    cost_surrogates: torch.Tensor
    """(C,) L_Ci^CLIP."""
    cost_penalties: torch.Tensor
    """(C,) kappa_i * ReLU(L_Ci^CLIP + (1 - gamma) (J_Ci - d_i))."""
    clip_fraction: torch.Tensor
    """Share of samples whose ratio left [1 - eps, 1 + eps]."""


def p3o_policy_loss(
    new_logp: torch.Tensor,
    old_logp: torch.Tensor,
    advantages: torch.Tensor,
    cost_advantages: torch.Tensor,
    j_costs: torch.Tensor,
    cost_limits: torch.Tensor,
    kappa: torch.Tensor,
    clip: float,
    gamma: float,
    normalize_advantages: bool = True,
) -> P3OLossTerms:
    """The P3O policy loss of a batch.

    Args:
        new_logp, old_logp: (B,) log pi_theta(a|s) and log pi_old(a|s).
        advantages: (B,) reward advantages.
        cost_advantages: (B, C) cost advantages.
        j_costs: (C,) current discounted cost estimates J_Ci.
        cost_limits: (C,) limits d_i, in the units of J (discounted sums).
        kappa: (C,) penalty weights.
        clip: ratio clip epsilon.
        gamma: discount factor.
        normalize_advantages: standardize A and each column of A_C over the batch.
    """
    if normalize_advantages:
        advantages = normalize(advantages)
        cost_advantages = normalize(cost_advantages)
    ratio = torch.exp(new_logp - old_logp)  # r = pi_theta / pi_old
    ratio_c = ratio.clamp(1.0 - clip, 1.0 + clip)
    # L_R^CLIP = -E[min(r A, clip(r) A)]
    reward_surrogate = -torch.min(ratio * advantages, ratio_c * advantages).mean()
    # L_Ci^CLIP = E[max(r A_Ci, clip(r) A_Ci)]
    cost_surrogates = torch.max(ratio[:, None] * cost_advantages, ratio_c[:, None] * cost_advantages).mean(0)
    # kappa_i * ReLU(L_Ci^CLIP + (1 - gamma) (J_Ci - d_i))
    cost_penalties = kappa * torch.relu(cost_surrogates + (1.0 - gamma) * (j_costs - cost_limits))
    total = reward_surrogate + cost_penalties.sum()
    clip_fraction = ((ratio - 1.0).abs() > clip).float().mean()
    return P3OLossTerms(total, reward_surrogate, cost_surrogates, cost_penalties, clip_fraction)


def imitation_loss(mean: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Weighted mean over the batch of the squared error summed over the action: sum_b w_b ||mu_b -
    target_b||^2 / sum_b w_b (mean (B, nq), target (B, nq), weight (B,) >= 0, not all 0)."""
    err = (mean - target).square().sum(-1)
    return (weight * err).sum() / weight.sum()


def teacher_departure(u_teacher: torch.Tensor, u_nominal: torch.Tensor, tol: float = 1e-4) -> torch.Tensor:
    """(N,) bool: the teacher's normalized action differs from the nominal IK's (it evades) by more than
    ``tol`` in some joint."""
    return (u_teacher - u_nominal).abs().amax(-1) > tol


def gaussian_kl(mu0: torch.Tensor, std0: torch.Tensor, mu1: torch.Tensor, std1: torch.Tensor) -> torch.Tensor:
    """Mean KL(N0 || N1) over the batch of diagonal Gaussians (B, A) -> scalar."""
    kl = torch.log(std1 / std0) + (std0.square() + (mu0 - mu1).square()) / (2.0 * std1.square()) - 0.5
    return kl.sum(-1).mean()


def log_prob(dist: Normal, actions: torch.Tensor) -> torch.Tensor:
    """Joint log-probability (B,) of actions (B, A) under a diagonal Gaussian."""
    return dist.log_prob(actions).sum(-1)
