"""The paper's four reward terms (Table "Reward and Cost Functions"), batched, each logged separately."""

from __future__ import annotations

import torch

REWARD_NAMES: tuple[str, ...] = ("position", "orientation", "smoothness_1", "smoothness_2")
"""Keys of ``StepOutput.rewards``; ``StepOutput.reward`` is their sum."""

SMOOTH_1 = 1.0e-3
"""Weight of the first-difference command smoothness term."""
SMOOTH_2 = 1.0e-4
"""Weight of the second-difference command smoothness term."""


def rotation_angle(R_a: torch.Tensor, R_b: torch.Tensor) -> torch.Tensor:
    """Angle [rad] of R_a^T R_b for (N, 3, 3) rotations, via atan2 (accurate near 0 and pi)."""
    Rr = R_a.transpose(-1, -2) @ R_b
    vee = torch.stack([Rr[:, 2, 1] - Rr[:, 1, 2], Rr[:, 0, 2] - Rr[:, 2, 0], Rr[:, 1, 0] - Rr[:, 0, 1]], -1)
    tr = Rr[:, 0, 0] + Rr[:, 1, 1] + Rr[:, 2, 2]
    return torch.atan2(vee.norm(dim=-1), tr - 1.0)


def compute_rewards(
    T_ee: torch.Tensor,
    T_target: torch.Tensor,
    q_des: torch.Tensor,
    q_des_prev: torch.Tensor,
    q_des_prev2: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """The four terms, each (N,).

    * position: ``1 - clip(|p_target - p_ee|^2, 0, 1)`` [m^2];
    * orientation: ``1 - 2 arccos(|(q_ee q_target^-1)_w|)`` = 1 - the rotation angle between them [rad];
    * smoothness_1: ``-1e-3 |q_des_t - q_des_{t-1}|^2``;
    * smoothness_2: ``-1e-4 |q_des_t - 2 q_des_{t-1} + q_des_{t-2}|^2``.

    Args:
        T_ee, T_target: (N, 4, 4) flange and target poses (same frame).
        q_des, q_des_prev, q_des_prev2: (N, nq) commands of this and the two previous ticks [rad].
    """
    d2 = ((T_target[:, :3, 3] - T_ee[:, :3, 3]) ** 2).sum(-1)
    return {
        "position": 1.0 - d2.clamp(0.0, 1.0),
        "orientation": 1.0 - rotation_angle(T_ee[:, :3, :3], T_target[:, :3, :3]),
        "smoothness_1": -SMOOTH_1 * ((q_des - q_des_prev) ** 2).sum(-1),
        "smoothness_2": -SMOOTH_2 * ((q_des - 2 * q_des_prev + q_des_prev2) ** 2).sum(-1),
    }
