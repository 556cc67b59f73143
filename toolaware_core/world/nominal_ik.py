"""The nominal controller of the training world: batched damped-least-squares differential IK in torch.

A pinocchio-free port of :func:`toolaware_core.control.ik.diff_ik_step` (the numpy reference;
``tests/world/test_nominal_ik.py`` checks they agree): the local pose error
``err = log6(T_base_ee^-1 T_base_target)`` is rotated to base axes, scaled by ``gain`` and clipped to
the EE speed caps (the flange roll unwound when the short way would pass the last joint's limit,
:mod:`toolaware_core.robot.roll_unwind`); joint speeds are scaled uniformly to stay under
``joint_speed_fraction`` of the limits; the target is clamped inside the position limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from toolaware_core.robot.fk_torch import BatchedKinematics
from toolaware_core.robot.roll_unwind import unwind_roll
from toolaware_core.workcell.schema import Workcell


@dataclass(frozen=True)
class NominalIKConfig:
    """Gains and limits of the nominal differential IK (defaults equal ``control.ik.DiffIKConfig``)."""

    gain: float = 5.0
    """Proportional gain on the pose error [1/s]."""
    damping: float = 0.05
    """Damping of the least-squares solve [m] (lambda in J^T (J J^T + lambda^2 I)^-1)."""
    ee_speed: float = 0.5
    """Cap on the commanded end-effector linear speed [m/s]."""
    ee_ang_speed: float = 2.0
    """Cap on the commanded angular speed [rad/s]."""
    joint_speed_fraction: float = 0.8
    """Commanded joint speeds stay below this fraction of the limits."""
    limit_margin: float = 0.02
    """Joint position targets stay this far inside the limits [rad]."""


def nominal_ik_config(workcell: Workcell, gain: float, speed_margin: float) -> NominalIKConfig:
    """The nominal controller's IK for a workcell: ``gain`` [1/s], and at most ``speed_margin`` of the
    cell's EE and joint speed limits (``WorldConfig.ik_gain`` and ``ik_speed_margin``)."""
    lim = workcell.limits
    return NominalIKConfig(
        gain=gain,
        ee_speed=speed_margin * lim.ee_speed,
        joint_speed_fraction=speed_margin * lim.joint_speed_fraction,
    )


def _skew(w: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(w[..., 0])
    return torch.stack(
        [z, -w[..., 2], w[..., 1], w[..., 2], z, -w[..., 0], -w[..., 1], w[..., 0], z], dim=-1
    ).reshape(*w.shape[:-1], 3, 3)


def log3(R: torch.Tensor) -> torch.Tensor:
    """Rotation vector (..., 3) [rad] of rotation matrices (..., 3, 3), robust near 0 and pi."""
    vee = torch.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    s2 = vee.norm(dim=-1)  # 2 sin(theta)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    theta = torch.atan2(s2, tr - 1.0)
    small = theta < 1e-4
    factor = torch.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * torch.sin(theta).clamp(min=1e-12)))
    w = vee * factor[..., None]
    # near pi: S = (R + R^T)/2 = cos I + (1 - cos) a a^T; take the column k of the largest diagonal
    cos_t = torch.cos(theta)
    S = (R + R.transpose(-1, -2)) / 2
    diag = torch.diagonal(S, dim1=-2, dim2=-1)
    k = diag.argmax(dim=-1)
    col = torch.gather(S, -1, k[..., None, None].expand(*k.shape, 3, 1)).squeeze(-1)
    col = col - cos_t[..., None] * torch.nn.functional.one_hot(k, 3).to(R.dtype)
    ckk = torch.gather(diag, -1, k[..., None]).squeeze(-1)
    ak = torch.sqrt(((ckk - cos_t) / (1 - cos_t).clamp(min=1e-12)).clamp(min=0))
    axis = col / ((1 - cos_t) * ak).clamp(min=1e-12)[..., None]
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    sign = torch.where((axis * vee).sum(-1) < 0, -1.0, 1.0).to(R.dtype)
    w_pi = axis * (theta * sign)[..., None]
    near_pi = theta > math.pi - 1e-2
    return torch.where(near_pi[..., None], w_pi, w)


def log6(T: torch.Tensor) -> torch.Tensor:
    """Twist (..., 6) [m, rad] (linear first, as pinocchio's ``log6``) of transforms (..., 4, 4)."""
    w = log3(T[..., :3, :3])
    p = T[..., :3, 3]
    theta = w.norm(dim=-1)
    W = _skew(w)
    half = theta / 2
    small = theta < 1e-4
    # V^-1 = I - W/2 + (1 - (theta/2) cot(theta/2)) / theta^2 W^2
    coef = torch.where(
        small,
        1.0 / 12.0 + theta**2 / 720.0,
        (1.0 - half * torch.cos(half) / torch.sin(half).clamp(min=1e-12)) / (theta**2).clamp(min=1e-24),
    )
    v = p - 0.5 * (W @ p[..., None]).squeeze(-1) + coef[..., None] * (W @ (W @ p[..., None])).squeeze(-1)
    return torch.cat([v, w], dim=-1)


def pose_error_local(T_base_ee: torch.Tensor, T_base_target: torch.Tensor) -> torch.Tensor:
    """``log6(T_base_ee^-1 T_base_target)`` (N, 6): the local flange pose error [m, rad]."""
    R = T_base_ee[..., :3, :3]
    Rt = R.transpose(-1, -2)
    T_rel = torch.zeros_like(T_base_ee)
    T_rel[..., :3, :3] = Rt @ T_base_target[..., :3, :3]
    T_rel[..., :3, 3] = (Rt @ (T_base_target[..., :3, 3] - T_base_ee[..., :3, 3])[..., None]).squeeze(-1)
    T_rel[..., 3, 3] = 1.0
    return log6(T_rel)


def diff_ik_step_batched(
    kin: BatchedKinematics,
    q: torch.Tensor,
    T_base_target: torch.Tensor,
    dt: float,
    q_lower: torch.Tensor,
    q_upper: torch.Tensor,
    dq_max: torch.Tensor,
    cfg: NominalIKConfig | None = None,
) -> torch.Tensor:
    """One tick of damped-least-squares differential IK for N robots.

    Args:
        kin: batched kinematics whose frame 0 is the flange.
        q: (N, nq) joint positions [rad].
        T_base_target: (N, 4, 4) target flange poses, base frame.
        dt: control period [s].
        q_lower, q_upper, dq_max: (nq,) limits [rad, rad/s].

    Returns:
        q_des (N, nq) [rad].
    """
    cfg = cfg or NominalIKConfig()
    T, J = kin.jacobian(q)
    err = pose_error_local(T, T_base_target)
    R = T[:, :3, :3]
    v_lin = (R @ err[:, :3, None]).squeeze(-1) * cfg.gain
    w = (R @ err[:, 3:, None]).squeeze(-1)
    # the flange roll the long way round when the short way would pass the last joint's limit
    w = unwind_roll(w, J[:, 3:, -1], q[:, -1], q_lower[-1], q_upper[-1], cfg.limit_margin)
    v_ang = w * cfg.gain
    lin = v_lin.norm(dim=-1, keepdim=True)
    ang = v_ang.norm(dim=-1, keepdim=True)
    v_lin = v_lin * torch.where(lin > cfg.ee_speed, cfg.ee_speed / lin.clamp(min=1e-12), torch.ones_like(lin))
    v_ang = v_ang * torch.where(
        ang > cfg.ee_ang_speed, cfg.ee_ang_speed / ang.clamp(min=1e-12), torch.ones_like(ang)
    )
    v = torch.cat([v_lin, v_ang], dim=-1)
    A = J @ J.transpose(1, 2) + (cfg.damping**2) * torch.eye(6, dtype=q.dtype, device=q.device)
    dq = (J.transpose(1, 2) @ torch.linalg.solve_ex(A, v[..., None])[0]).squeeze(-1)
    scale = (dq.abs() / (cfg.joint_speed_fraction * dq_max)).max(dim=-1, keepdim=True).values
    dq = dq / scale.clamp(min=1.0)
    q_des = q + dq * dt
    return torch.minimum(torch.maximum(q_des, q_lower + cfg.limit_margin), q_upper - cfg.limit_margin)
