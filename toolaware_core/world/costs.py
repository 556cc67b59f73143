"""The CMDP's cost indicators (the paper's cost table), batched over N environments.

Order of the columns everywhere: :data:`COST_NAMES`. Each is 1.0 when violated this tick, else 0.0.
"""

from __future__ import annotations

import torch

from toolaware_core.geometry.sdf_torch import BIG, prism_sdf, segment_prism_distance, segment_segment_distance

COST_NAMES: tuple[str, ...] = ("collision", "tool_violation", "ee_speed", "joint_speed")
"""Cost columns (docs/interfaces.md)."""


def scene_sdf(p: torch.Tensor, prism: torch.Tensor, on: torch.Tensor, fixtures: torch.Tensor) -> torch.Tensor:
    """ESDF of points to obstacles and fixtures.

    Args:
        p: (N, P, 3) points, world frame [m].
        prism: (N, K, PRISM_DIM) obstacles; on: (N, K) bool.
        fixtures: (F, PRISM_DIM) fixture prisms.

    Returns:
        (N, P) signed distance [m].
    """
    d = prism_sdf(p[:, :, None, :], prism[:, None])
    d = (
        torch.where(on[:, None], d, torch.full_like(d, BIG)).amin(-1)
        if prism.shape[1]
        else p[..., 0] * 0 + BIG
    )
    if fixtures.shape[0]:
        d = torch.minimum(d, prism_sdf(p[:, :, None, :], fixtures[None, None]).amin(-1))
    return d


def capsule_clearance(
    p0: torch.Tensor,
    p1: torch.Tensor,
    radius: torch.Tensor,
    prism: torch.Tensor,
    on: torch.Tensor,
    fixtures: torch.Tensor,
    fixture_mask: torch.Tensor,
    rounds: int = 5,
    exact_within: float = 0.1,
) -> torch.Tensor:
    """Signed distance of each capsule to the obstacles and fixtures (N, C) [m] (< 0: penetration).

    A cheap lower bound first: the SDF is 1-Lipschitz, so the segment's distance is at least
    ``sdf(midpoint) - length / 2``. Pairs whose bound minus the radius is below ``exact_within`` get the
    bracketing search (:func:`segment_prism_distance`, error at most (1/8)^rounds of the capsule
    length: 0.014 mm on a 0.45 m link); the others keep the bound. So the result is exact (to that
    error) wherever it is below ``exact_within`` [m], collision included, and a lower bound above it.

    Args:
        p0, p1: (N, C, 3) capsule segments; radius: (C,) [m].
        prism, on: obstacles (N, K, PRISM_DIM), (N, K) bool.
        fixtures: (F, PRISM_DIM); fixture_mask: (C, F) bool, pairs that count (the base link standing
            on the table is excluded).
        rounds: search rounds.
        exact_within: clearance below which the distance is computed exactly [m].
    """
    N, Cn = p0.shape[:2]
    F = fixtures.shape[0]
    allp = torch.cat([prism, fixtures[None].expand(N, F, -1)], 1)  # (N, K + F, PRISM_DIM)
    M = allp.shape[1]
    if M == 0:
        return torch.full((N, Cn), BIG, dtype=p0.dtype, device=p0.device) - radius
    mask = torch.cat([on[:, None, :].expand(N, Cn, -1), fixture_mask[None].expand(N, Cn, F)], -1)
    mid = (p0 + p1) / 2
    half = (p1 - p0).norm(dim=-1) / 2
    d = prism_sdf(mid[:, :, None], allp[:, None]) - half[..., None]  # (N, C, M) lower bound
    d = d + (~mask) * BIG
    near = torch.nonzero(d - radius[:, None] < exact_within, as_tuple=True)
    if near[0].numel():
        n, c, m = near
        exact = segment_prism_distance(p0[n, c], p1[n, c], allp[n, m], rounds)
        d = d.index_put(near, exact)
    return d.amin(-1) - radius


def self_collision(
    p0: torch.Tensor, p1: torch.Tensor, radius: torch.Tensor, pairs: torch.Tensor
) -> torch.Tensor:
    """(N,) bool: any capsule pair ``pairs`` (P, 2) long closer than the sum of its radii."""
    if pairs.shape[0] == 0:
        return torch.zeros(p0.shape[0], dtype=torch.bool, device=p0.device)
    i, j = pairs[:, 0], pairs[:, 1]
    d = segment_segment_distance(p0[:, i], p1[:, i], p0[:, j], p1[:, j])
    return (d < radius[i] + radius[j]).any(-1)


def tool_violation(corner_sdf: torch.Tensor, protective: torch.Tensor, resolution: float) -> torch.Tensor:
    """(N,) bool: in Protective mode, any tool-box corner ESDF (N, 8) below half a voxel [m]."""
    return protective & (corner_sdf < resolution / 2).any(-1)


def ee_speed_violation(v_ee: torch.Tensor, limit: float) -> torch.Tensor:
    """(N,) bool: flange linear speed |v_ee| (v_ee (N, 3) [m/s]) above ``limit`` [m/s]."""
    return v_ee.norm(dim=-1) > limit


def joint_speed_violation(dq: torch.Tensor, dq_max: torch.Tensor, fraction: float) -> torch.Tensor:
    """(N,) bool: any |dq_i| (N, nq) above ``fraction * dq_max_i`` [rad/s]."""
    return (dq.abs() > fraction * dq_max).any(-1)
