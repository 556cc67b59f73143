"""Safety-critic targets by fitted value iteration, and the training losses.

The safety critic of constraint i (Srinivasan et al. 2020; paper, Safety Critic) is the discounted
probability of a future violation under the nominal controller:

    V(s) = c(s) + (1 - c(s)) * gamma * E[V(s')]  in [0, 1],

with c the indicator cost of the state. We fit it by value iteration: the target of a stored state s_t is

    y_t = k_t + (1 - k_t) * gamma * ( (1 - done_t) * V_target(s_{t+1}) + done_t * C_t )

where k_t is the cost of state s_t (the cost the world returned with that observation, 0 after a reset),
C_t the cost the world returned for the step from s_t (the cost of s_{t+1}), done_t whether that step
ended the episode (then s_{t+1} is not observed: the next observation is a new episode's, and the
terminal state's own cost C_t stands for its value), and V_target a slowly updated copy of the critic.

gamma = 0.96 per 50 Hz tick: 1 / (1 - gamma) = 25 ticks = 0.5 s effective horizon, the horizon of the
evaluation label "a violation within the next 0.5 s".
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def fvi_targets(
    state_cost: torch.Tensor,
    step_cost: torch.Tensor,
    done: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float,
) -> torch.Tensor:
    """Value-iteration targets y (same shape as the inputs, any shape).

    Args:
        state_cost: k_t in {0, 1}, cost of the state whose value is fitted.
        step_cost: C_t in {0, 1}, cost of the next state (returned by the step from s_t).
        done: whether the step from s_t ended the episode (bool or {0, 1}).
        next_value: V_target(s_{t+1}) in [0, 1] (ignored where done).
        gamma: discount per tick.
    """
    d = done.to(next_value.dtype)
    boot = (1.0 - d) * next_value + d * step_cost.to(next_value.dtype)
    k = state_cost.to(next_value.dtype)
    return k + (1.0 - k) * gamma * boot


def occupancy_pos_weight(labels: torch.Tensor, max_weight: float) -> float:
    """Weight of occupied cells: sqrt(#free / #occupied) of ``labels`` (bool / {0, 1}), at least 1 and at
    most ``max_weight`` (a ``max_weight`` below 1 is that constant weight: occupied cells count less)."""
    pos = float(labels.float().sum())
    neg = float(labels.numel()) - pos
    if pos <= 0:
        return 1.0
    return float(min(max((neg / pos) ** 0.5, 1.0), max_weight))


def weighted_bce_with_logits(
    logits: torch.Tensor,
    target: torch.Tensor,
    pos_weight: float | torch.Tensor = 1.0,
    mask: torch.Tensor | None = None,
    cell_weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean of  -u * (w * y * log sigma(x) + (1 - y) * log(1 - sigma(x)))  over the cells (where ``mask``).

    Class-imbalance weighting: occupied cells (y = 1) count ``pos_weight`` times (a number, or a tensor
    of per-cell weights that broadcasts against ``logits``); ``cell_weight`` (u,
    same shape as ``logits``; default 1) weights cells on top of it. Numerically stable
    (log sigma(x) = -softplus(-x)).
    """
    y = target.to(logits.dtype)
    loss = pos_weight * y * F.softplus(-logits) + (1.0 - y) * F.softplus(logits)
    if cell_weight is not None:
        loss = loss * cell_weight.to(logits.dtype)
    if mask is None:
        return loss.mean()
    m = mask.to(logits.dtype)
    return (loss * m).sum() / m.sum().clamp_min(1.0)


@torch.no_grad()
def polyak_update(target: torch.nn.Module, source: torch.nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * source, parameters and floating buffers."""
    for pt, ps in zip(target.parameters(), source.parameters(), strict=True):
        pt.lerp_(ps, tau)
    for bt, bs in zip(target.buffers(), source.buffers(), strict=True):
        if bt.dtype.is_floating_point:
            bt.copy_(bs)
