"""Proprioceptive features shared by the training world, the perception model, the policy and the runtime.

One function builds the vector everywhere, so training and deployment cannot drift apart.
All poses are in the robot base frame.
"""

from __future__ import annotations

import torch

JOINT_HISTORY = 3
"""Joint-position history length H (current and two previous control ticks)."""

MODE_ENGAGE = 0.0
"""Mode feature value of Engage mode (the tool may touch)."""
MODE_PROTECTIVE = 1.0
"""Mode feature value of Protective mode (the tool box counts as body)."""


TARGET_JUMP_MPS = 1.0
"""A target that moved faster than this since the last tick jumped to a new waypoint rather than
moving along a path: :func:`target_velocity` reads 0 for it [m/s] (2 cm in one 50 Hz tick)."""


def target_velocity(
    p_target: torch.Tensor, p_target_prev: torch.Tensor, dt: float, jump_mps: float = TARGET_JUMP_MPS
) -> torch.Tensor:
    """(N, 3) target flange velocity [m/s] (base frame) from its position this tick and last tick, (N, 3)
    each [m]: the finite difference over the control period ``dt`` [s], 0 where it exceeds ``jump_mps``
    (a new waypoint, not a moving one). The batched world and the runtime controller both call it, so
    the critic's path look-ahead (``PerceptionConfig.path_target_motion``) reads the same input in
    training and at run time."""
    v = (p_target - p_target_prev) / dt
    return torch.where(v.norm(dim=-1, keepdim=True) > jump_mps, torch.zeros_like(v), v)


def rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """Continuous 6D rotation code (first two columns of R): (..., 3, 3) -> (..., 6)."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def proprio_dim(nq: int) -> int:
    """Length of the proprioceptive vector for a robot with ``nq`` joints."""
    return JOINT_HISTORY * nq + 3 + 6 + 3 + 6 + 3 + 3 + 1


def build_proprio(
    q_hist: torch.Tensor,
    T_base_ee: torch.Tensor,
    T_base_target: torch.Tensor,
    tool_size: torch.Tensor,
    tool_offset: torch.Tensor,
    mode: torch.Tensor,
) -> torch.Tensor:
    """Proprioceptive vector (N, proprio_dim(nq)).

    Args:
        q_hist: (N, H, nq) joint positions [rad], newest first (H = JOINT_HISTORY).
        T_base_ee: (N, 4, 4) current flange pose.
        T_base_target: (N, 4, 4) target flange pose.
        tool_size: (N, 3) tool box edge lengths [m] (flange frame).
        tool_offset: (N, 3) tool box centre in the flange frame [m].
        mode: (N,) MODE_ENGAGE or MODE_PROTECTIVE.

    Layout: [q_hist (H*nq), p_ee (3), R_ee 6D (6), p_target (3), R_target 6D (6),
    tool_size (3), tool_offset (3), mode (1)].
    """
    n = q_hist.shape[0]
    return torch.cat(
        [
            q_hist.reshape(n, -1),
            T_base_ee[:, :3, 3],
            rotation_6d(T_base_ee[:, :3, :3]),
            T_base_target[:, :3, 3],
            rotation_6d(T_base_target[:, :3, :3]),
            tool_size,
            tool_offset,
            mode.reshape(n, 1).to(q_hist.dtype),
        ],
        dim=-1,
    )
