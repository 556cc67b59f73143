"""The critic switch and a batched IK refinement in torch, for the training world and evaluation.

The runtime controller (``toolaware_core.control``) does the same with pinocchio on one robot; this
is the batched, pinocchio-free version used where the policy is trained and evaluated:

* ``V = max(V_body, V_tool)`` in Protective mode, ``V = V_body`` in Engage mode.
* ``V < threshold``: the policy output ``q + a`` seeds a damped Gauss-Newton refinement toward the
  target; otherwise ``q + a`` is used directly.
* The IK result is rate-limited: the joint step is scaled down uniformly to at most
  ``joint_speed_fraction * dq_max * dt`` per joint and to an end-effector speed of ``ee_speed``. The
  policy's residual is bounded by construction (:class:`~toolaware_core.policy.actor_critic.Policy`).
  Both are clamped inside the position limits.
"""

from __future__ import annotations

import torch

from toolaware_core.perception.features import MODE_PROTECTIVE
from toolaware_core.robot.fk_torch import BatchedKinematics
from toolaware_core.robot.roll_unwind import unwind_roll


def quat_from_matrix(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (N, 4) as (w, x, y, z) with w >= 0 from rotations (N, 3, 3)."""
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    t = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = t.argmax(-1)
    s = torch.sqrt(t.gather(-1, k[:, None]).clamp_min(1e-12)).squeeze(-1) * 2.0  # 4 * largest component
    q_w = torch.stack(
        [
            0.25 * s,
            (R[:, 2, 1] - R[:, 1, 2]) / s,
            (R[:, 0, 2] - R[:, 2, 0]) / s,
            (R[:, 1, 0] - R[:, 0, 1]) / s,
        ],
        -1,
    )
    q_x = torch.stack(
        [
            (R[:, 2, 1] - R[:, 1, 2]) / s,
            0.25 * s,
            (R[:, 0, 1] + R[:, 1, 0]) / s,
            (R[:, 0, 2] + R[:, 2, 0]) / s,
        ],
        -1,
    )
    q_y = torch.stack(
        [
            (R[:, 0, 2] - R[:, 2, 0]) / s,
            (R[:, 0, 1] + R[:, 1, 0]) / s,
            0.25 * s,
            (R[:, 1, 2] + R[:, 2, 1]) / s,
        ],
        -1,
    )
    q_z = torch.stack(
        [
            (R[:, 1, 0] - R[:, 0, 1]) / s,
            (R[:, 0, 2] + R[:, 2, 0]) / s,
            (R[:, 1, 2] + R[:, 2, 1]) / s,
            0.25 * s,
        ],
        -1,
    )
    cand = torch.stack([q_w, q_x, q_y, q_z], 1)  # (N, 4 candidates, 4)
    q = cand[torch.arange(R.shape[0], device=R.device), k]
    q = q * torch.where(q[:, :1] < 0, -1.0, 1.0)
    return q / q.norm(dim=-1, keepdim=True)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Rotation vectors (N, 3) [rad] (axis * angle, angle in [0, pi]) of rotations (N, 3, 3)."""
    q = quat_from_matrix(R)
    v = q[:, 1:]
    n = v.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(n, q[:, :1])
    # angle / n -> 2 as n -> 0 (first order), avoiding 0/0.
    scale = torch.where(n > 1e-7, angle / n.clamp_min(1e-12), torch.full_like(n, 2.0))
    return v * scale


def pose_error(T: torch.Tensor, T_target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Position error (N, 3) [m] and rotation error (N, 3) [rad], both in base axes (target minus current)."""
    dp = T_target[:, :3, 3] - T[:, :3, 3]
    dr = so3_log(T_target[:, :3, :3] @ T[:, :3, :3].transpose(1, 2))
    return dp, dr


def refine_ik(
    kin: BatchedKinematics,
    q_seed: torch.Tensor,
    T_base_target: torch.Tensor,
    q_lower: torch.Tensor,
    q_upper: torch.Tensor,
    iterations: int = 3,
    damping: float = 1e-8,
    max_step: float = 0.3,
) -> torch.Tensor:
    """Batched damped Gauss-Newton IK from seeds q_seed (N, nq) toward targets (N, 4, 4); returns q (N, nq).

    Each iteration: ``dq = J^T (J J^T + lambda I)^-1 [dp; dr]`` with J the base-frame (world-aligned)
    Jacobian of the flange, lambda = damping + 1e-3 |err|^2, the step scaled to at most ``max_step`` rad;
    the flange roll is unwound when the short way would pass the last joint's limit
    (:mod:`toolaware_core.robot.roll_unwind`).
    """
    q = q_seed.clone()
    eye = torch.eye(6, dtype=q.dtype, device=q.device)
    for _ in range(iterations):
        T, J = kin.jacobian(q)
        dp, dr = pose_error(T, T_base_target)
        dr = unwind_roll(dr, J[:, 3:, -1], q[:, -1], q_lower[-1], q_upper[-1])  # the long way round a limit
        err = torch.cat([dp, dr], -1)
        lam = damping + 1e-3 * err.square().sum(-1)
        A = J @ J.transpose(1, 2) + lam[:, None, None] * eye
        dq = (J.transpose(1, 2) @ torch.linalg.solve(A, err[..., None])).squeeze(-1)
        big = dq.abs().amax(-1, keepdim=True)
        dq = dq * torch.where(big > max_step, max_step / big.clamp_min(1e-12), torch.ones_like(big))
        q = torch.minimum(torch.maximum(q + dq, q_lower), q_upper)
    return q


def critic_value(v_body: torch.Tensor, v_tool: torch.Tensor, mode: torch.Tensor) -> torch.Tensor:
    """Aggregated safety value (N,): max(V_body, V_tool) in Protective mode, V_body in Engage mode."""
    protective = mode.to(v_body.dtype) == MODE_PROTECTIVE
    return torch.where(protective, torch.maximum(v_body, v_tool), v_body)


def rate_limit(
    kin: BatchedKinematics,
    q: torch.Tensor,
    q_des: torch.Tensor,
    max_joint_step: torch.Tensor,
    max_ee_step: float,
    q_lower: torch.Tensor,
    q_upper: torch.Tensor,
) -> torch.Tensor:
    """Scale q_des - q (N, nq) uniformly so every |dq_j| <= max_joint_step_j [rad] and the flange moves at most
    ``max_ee_step`` [m] to first order; then clamp into [q_lower, q_upper]."""
    dq = q_des - q
    s_joint = (dq.abs() / max_joint_step).amax(-1)
    _, J = kin.jacobian(q)
    ee_step = (J[:, :3] @ dq[..., None]).squeeze(-1).norm(dim=-1)
    s = torch.maximum(s_joint, ee_step / max_ee_step).clamp_min(1.0)
    return torch.minimum(torch.maximum(q + dq / s[:, None], q_lower), q_upper)


def switch_command(
    kin: BatchedKinematics,
    q: torch.Tensor,
    residual: torch.Tensor,
    T_base_target: torch.Tensor,
    v: torch.Tensor,
    threshold: float,
    q_lower: torch.Tensor,
    q_upper: torch.Tensor,
    max_joint_step: torch.Tensor,
    max_ee_step: float,
    ik_iterations: int = 3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The switched joint target (N, nq) and the IK-branch mask (N,) bool.

    Args:
        kin: batched kinematics of the flange.
        q: (N, nq) current joints [rad]; residual: (N, nq) policy output a [rad].
        T_base_target: (N, 4, 4) target flange pose.
        v: (N,) aggregated critic value (:func:`critic_value`).
        threshold: V below it takes the IK branch.
        q_lower, q_upper: (nq,) limits; max_joint_step: (nq,) [rad per tick]; max_ee_step [m per tick].
    """
    q_rl = torch.minimum(torch.maximum(q + residual, q_lower), q_upper)
    use_ik = v < threshold
    if not bool(use_ik.any()):
        return q_rl, use_ik
    q_ik = refine_ik(kin, q_rl, T_base_target, q_lower, q_upper, iterations=ik_iterations)
    q_ik = rate_limit(kin, q, q_ik, max_joint_step, max_ee_step, q_lower, q_upper)
    return torch.where(use_ik[:, None], q_ik, q_rl), use_ik
