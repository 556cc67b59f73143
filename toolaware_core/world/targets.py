"""Reachable target poses: a pool of IK-solved configurations drawn from the workcell's target ranges.

Poses are drawn uniformly from ``workcell.targets`` (position box and roll-pitch-yaw box, base frame),
solved by batched damped Gauss-Newton from seeds around the home configuration, and kept when the
solve converged inside the joint limits with no self-collision and clear of the fixtures. The pool
holds the solved configurations; each episode draws its start configuration and its target from it
(the target pose is the FK of the solved configuration, so it is exactly reachable). Clearance from
the episode's obstacles is enforced when the obstacles are placed (:mod:`toolaware_core.world.world`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from toolaware_core.errors import WorkcellError
from toolaware_core.robot.chain import KinematicChain
from toolaware_core.robot.fk_torch import BatchedKinematics
from toolaware_core.workcell.schema import TargetSampling
from toolaware_core.world.nominal_ik import pose_error_local
from toolaware_core.world.scene import uniform


def rpy_to_matrix_torch(rpy: torch.Tensor) -> torch.Tensor:
    """(N, 3) roll, pitch, yaw [rad] -> (N, 3, 3), R = Rz(yaw) Ry(pitch) Rx(roll) (URDF)."""
    r, p, y = rpy[:, 0], rpy[:, 1], rpy[:, 2]
    cr, sr, cp, sp, cy, sy = (
        torch.cos(r),
        torch.sin(r),
        torch.cos(p),
        torch.sin(p),
        torch.cos(y),
        torch.sin(y),
    )
    return torch.stack(
        [
            cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr,
        ],
        -1,
    ).reshape(-1, 3, 3)  # fmt: skip


def solve_ik_batched(
    kin: BatchedKinematics,
    T_target: torch.Tensor,
    q_seed: torch.Tensor,
    q_lower: torch.Tensor,
    q_upper: torch.Tensor,
    iters: int = 60,
    max_step: float = 0.3,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Damped Gauss-Newton IK for N targets (N, 4, 4) from seeds (N, nq).

    Returns:
        q (N, nq) [rad] within the limits, position error (N,) [m], rotation error (N,) [rad].
    """
    q = q_seed.clone()
    eye = torch.eye(6, dtype=q.dtype, device=q.device)
    for _ in range(iters):
        T, J = kin.jacobian(q)
        err = pose_error_local(T, T_target)
        R = T[:, :3, :3]
        v = torch.cat([(R @ err[:, :3, None]).squeeze(-1), (R @ err[:, 3:, None]).squeeze(-1)], -1)
        lam = 1e-6 + 1e-3 * (err * err).sum(-1)
        A = J @ J.transpose(1, 2) + lam[:, None, None] * eye
        dq = (J.transpose(1, 2) @ torch.linalg.solve_ex(A, v[..., None])[0]).squeeze(-1)
        step = dq.abs().max(-1, keepdim=True).values
        dq = dq * (max_step / step.clamp(min=max_step))
        q = torch.minimum(torch.maximum(q + dq, q_lower), q_upper)
    T = kin.frame_transforms(q)[:, 0]
    err = pose_error_local(T, T_target)
    return q, err[:, :3].norm(dim=-1), err[:, 3:].norm(dim=-1)


def _wrap_in(angle: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """Whether angles lie in [lo, hi] modulo 2 pi."""
    if hi - lo >= 2 * math.pi - 1e-9:
        return torch.ones_like(angle, dtype=torch.bool)
    return torch.remainder(angle - lo, 2 * math.pi) <= (hi - lo) + 1e-6


def build_target_pool(
    wc_targets: TargetSampling,
    chain: KinematicChain,
    kin: BatchedKinematics,
    size: int,
    gen: torch.Generator,
    valid_fn: Callable[[torch.Tensor], torch.Tensor],
    max_rounds: int = 8,
) -> torch.Tensor:
    """Solve ``size`` reachable configurations (size, nq) [rad] for the target ranges.

    Args:
        wc_targets: the workcell's :class:`~toolaware_core.workcell.schema.TargetSampling`.
        chain, kin: the robot (kin's frame 0 is the flange).
        size: pool size.
        gen: random generator on the device.
        valid_fn: callable (q (M, nq)) -> (M,) bool, extra checks (self-collision, fixtures).
        max_rounds: rounds of 2 x size candidates before giving up.

    Raises:
        WorkcellError: no candidate converged (the target ranges are out of reach).
    """
    dev, f = kin.device, kin.dtype
    ts = wc_targets
    t = lambda v: torch.tensor(v, dtype=f, device=dev)  # noqa: E731
    q_lo = torch.as_tensor(chain.q_lower, dtype=f, device=dev)
    q_hi = torch.as_tensor(chain.q_upper, dtype=f, device=dev)
    home = torch.as_tensor(chain.q_home, dtype=f, device=dev)
    found: list[torch.Tensor] = []
    n_found = 0
    for _ in range(max_rounds):
        m = 2 * size
        p = uniform(gen, t(ts.position_min), t(ts.position_max), (m, 3))
        rpy = uniform(gen, t(ts.rpy_min), t(ts.rpy_max), (m, 3))
        T = torch.zeros(m, 4, 4, dtype=f, device=dev)
        T[:, :3, :3] = rpy_to_matrix_torch(rpy)
        T[:, :3, 3] = p
        T[:, 3, 3] = 1
        # seed: home with a yaw turn of the first and last joints toward the target, plus noise
        seed = home.expand(m, -1).clone()
        seed[:, 0] = seed[:, 0] + torch.atan2(p[:, 1], p[:, 0])
        seed = seed + 0.3 * (torch.rand(m, chain.nq, generator=gen, device=dev, dtype=f) - 0.5)
        seed = torch.minimum(torch.maximum(seed, q_lo), q_hi)
        q, pe, re = solve_ik_batched(kin, T, seed, q_lo, q_hi)
        ok = (pe < 1e-3) & (re < 1e-2) & valid_fn(q)
        found.append(q[ok])
        n_found += int(ok.sum())
        if n_found >= size:
            break
    pool = torch.cat(found)
    if pool.shape[0] == 0:
        raise WorkcellError(
            "targets",
            {"position_min": ts.position_min, "position_max": ts.position_max},
            "target ranges the robot can reach without self-collision",
        )
    if pool.shape[0] < size:
        pool = pool.repeat(-(-size // pool.shape[0]), 1)
    return pool[:size]
