"""Rollout storage shaped (num_steps, num_envs, ...) and generalized advantage estimation.

GAE (Schulman et al. 2016) runs once for the reward and once per cost, with the same gamma and
lambda; the time-out bootstrap of rsl_rl is applied to the reward and the costs before it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    last_values: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns by GAE, for any trailing shape.

    Args:
        rewards: (T, N, ...) reward (or cost) of each transition.
        values: (T, N, ...) V(s_t) of the state each transition started from.
        dones: (T, N) 1.0 where the episode ended at that transition (the next state is a reset).
        last_values: (N, ...) V(s_T) of the state after the last transition.
        gamma, lam: discount and GAE lambda.

    Returns:
        advantages (T, N, ...) and returns = advantages + values (T, N, ...).
    """
    T = rewards.shape[0]
    extra = rewards.dim() - dones.dim()
    not_done = (1.0 - dones.to(rewards.dtype)).reshape(dones.shape + (1,) * extra)
    advantages = torch.zeros_like(rewards)
    gae = torch.zeros_like(last_values)
    for t in reversed(range(T)):
        next_values = last_values if t == T - 1 else values[t + 1]
        # delta_t = r_t + gamma * V(s_{t+1}) * (1 - done_t) - V(s_t)
        delta = rewards[t] + gamma * next_values * not_done[t] - values[t]
        # A_t = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}
        gae = delta + gamma * lam * not_done[t] * gae
        advantages[t] = gae
    return advantages, advantages + values


@dataclass
class Minibatch:
    """One minibatch (mb_ tensors, flattened over steps and envs)."""

    obs: torch.Tensor
    """(B, D) normalized observations."""
    actions: torch.Tensor
    """(B, nq) sampled normalized actions."""
    old_logp: torch.Tensor
    """(B,) log-probability of the actions under the rollout policy."""
    old_mu: torch.Tensor
    """(B, nq) rollout policy mean."""
    old_std: torch.Tensor
    """(B, nq) rollout policy std."""
    advantages: torch.Tensor
    """(B,) reward advantages."""
    returns: torch.Tensor
    """(B,) reward value targets."""
    cost_advantages: torch.Tensor
    """(B, C) cost advantages."""
    cost_returns: torch.Tensor
    """(B, C) cost value targets."""
    nominal: torch.Tensor
    """(B, nq) the imitation target's action in normalized units (the nominal IK or the teacher:
    ``P3OConfig.imitation_target``)."""
    imitation_weight: torch.Tensor
    """(B,) weight of each sample in the imitation loss (``P3OConfig.imitation_evasion_weight``)."""
    acted: torch.Tensor
    """(B,) 1 where the policy's action was executed, 0 where the switch's IK was
    (``P3OConfig.rollout_switch``); the policy terms of the loss count only the first."""


class RolloutStorage:
    """Buffers of one rollout, each shaped (num_steps, num_envs, ...).

    Args:
        num_steps: T ticks per rollout; num_envs: N; obs_dim: D; nq: action size; num_costs: C.
    """

    def __init__(
        self, num_steps: int, num_envs: int, obs_dim: int, nq: int, num_costs: int, device: torch.device | str
    ) -> None:
        T, N = num_steps, num_envs
        self.num_steps, self.num_envs = T, N
        z = lambda *s: torch.zeros(*s, device=device)  # noqa: E731
        self.obs = z(T, N, obs_dim)
        self.actions = z(T, N, nq)
        self.logp = z(T, N)
        self.mu = z(T, N, nq)
        self.std = z(T, N, nq)
        self.rewards = z(T, N)
        self.costs = z(T, N, num_costs)
        self.dones = z(T, N)
        self.values = z(T, N)
        self.cost_values = z(T, N, num_costs)
        self.nominal = z(T, N, nq)
        self.imitation_weight = torch.ones(T, N, device=device)
        self.acted = torch.ones(T, N, device=device)
        self.advantages = z(T, N)
        self.returns = z(T, N)
        self.cost_advantages = z(T, N, num_costs)
        self.cost_returns = z(T, N, num_costs)
        self.step = 0

    def add(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        logp: torch.Tensor,
        mu: torch.Tensor,
        std: torch.Tensor,
        rewards: torch.Tensor,
        costs: torch.Tensor,
        dones: torch.Tensor,
        values: torch.Tensor,
        cost_values: torch.Tensor,
        nominal: torch.Tensor,
        imitation_weight: torch.Tensor | None = None,
        acted: torch.Tensor | None = None,
    ) -> None:
        """Store one tick of N transitions (``imitation_weight`` (N,): None = 1 for every env; ``acted``
        (N,) bool: where the policy's action was executed, None = everywhere)."""
        t = self.step
        if t >= self.num_steps:
            raise IndexError(f"rollout storage is full ({self.num_steps} steps); call clear()")
        self.obs[t] = obs
        self.actions[t] = actions
        self.logp[t] = logp
        self.mu[t] = mu
        self.std[t] = std
        self.rewards[t] = rewards
        self.costs[t] = costs
        self.dones[t] = dones.float()
        self.values[t] = values
        self.cost_values[t] = cost_values
        self.nominal[t] = nominal
        if imitation_weight is None:
            self.imitation_weight[t] = 1.0
        else:
            self.imitation_weight[t] = imitation_weight
        self.acted[t] = 1.0 if acted is None else acted.float()
        self.step += 1

    def clear(self) -> None:
        """Start a new rollout."""
        self.step = 0

    def compute_returns(
        self, last_values: torch.Tensor, last_cost_values: torch.Tensor, gamma: float, lam: float
    ) -> None:
        """GAE for the reward and each cost (last_values (N,), last_cost_values (N, C))."""
        self.advantages, self.returns = compute_gae(
            self.rewards, self.values, self.dones, last_values, gamma, lam
        )
        self.cost_advantages, self.cost_returns = compute_gae(
            self.costs, self.cost_values, self.dones, last_cost_values, gamma, lam
        )

    def minibatches(
        self, num_minibatches: int, num_epochs: int, generator: torch.Generator | None = None
    ) -> Iterator[Minibatch]:
        """Random minibatches over the flattened (b_) batch, ``num_epochs`` passes."""
        B = self.num_steps * self.num_envs
        b_obs = self.obs.reshape(B, -1)
        b_actions = self.actions.reshape(B, -1)
        b_logp = self.logp.reshape(B)
        b_mu = self.mu.reshape(B, -1)
        b_std = self.std.reshape(B, -1)
        b_adv = self.advantages.reshape(B)
        b_ret = self.returns.reshape(B)
        b_cadv = self.cost_advantages.reshape(B, -1)
        b_cret = self.cost_returns.reshape(B, -1)
        b_nom = self.nominal.reshape(B, -1)
        b_imw = self.imitation_weight.reshape(B)
        b_acted = self.acted.reshape(B)
        mb_size = B // num_minibatches
        for _ in range(num_epochs):
            perm = torch.randperm(B, generator=generator, device="cpu").to(b_obs.device)
            for k in range(num_minibatches):
                idx = perm[k * mb_size : (k + 1) * mb_size]
                yield Minibatch(
                    obs=b_obs[idx],
                    actions=b_actions[idx],
                    old_logp=b_logp[idx],
                    old_mu=b_mu[idx],
                    old_std=b_std[idx],
                    advantages=b_adv[idx],
                    returns=b_ret[idx],
                    cost_advantages=b_cadv[idx],
                    cost_returns=b_cret[idx],
                    nominal=b_nom[idx],
                    imitation_weight=b_imw[idx],
                    acted=b_acted[idx],
                )
