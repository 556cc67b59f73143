"""Exact signed distances of the training world's primitives, batched in torch (CPU or CUDA).

Primitives (all lengths in metres, world frame unless stated):

* **Upright prism** (obstacles, fixtures): a 2D footprint extruded along world z. The footprint is a
  rounded rectangle in the prism's yawed frame: half extents (hx, hy) and corner radius rr. A box is
  ``rr = 0``; a vertical cylinder of radius R is ``hx = hy = 0, rr = R``. Packed as the last axis of a
  tensor with :data:`PRISM_DIM` entries ``[cx, cy, cos(yaw), sin(yaw), hx, hy, rr, zc, hz]``
  (footprint centre, yaw as cos/sin, half extents, corner radius, z centre, half height).
  The extrusion of an exact 2D SDF is exact in 3D, so :func:`prism_sdf` is exact.
* **Capsule** (robot links, tool cable): a segment p0-p1 and a radius.
* **Oriented box** (tool parts): centre, rotation, half extents.

Signed distance is negative inside. Every prism is convex, so the distance from a segment to a prism
is a 1D convex minimisation along the segment, solved by bracketing search
(:func:`segment_prism_distance`).
"""

from __future__ import annotations

import torch

PRISM_DIM = 9
"""Length of the packed prism parameter vector."""

BIG = 1.0e3
"""Distance used for absent primitives [m] (larger than any workcell)."""


def prism_sdf(p: torch.Tensor, prism: torch.Tensor) -> torch.Tensor:
    """Signed distance from points to upright prisms.

    Args:
        p: (..., 3) points, world frame [m].
        prism: (..., PRISM_DIM) packed prisms, broadcastable against ``p[..., 0]``.

    Returns:
        (...) signed distance [m], negative inside.
    """
    dx = p[..., 0] - prism[..., 0]
    dy = p[..., 1] - prism[..., 1]
    c, s = prism[..., 2], prism[..., 3]
    lx = (c * dx + s * dy).abs() - prism[..., 4]  # rotate by -yaw, fold into the first quadrant
    ly = (-s * dx + c * dy).abs() - prism[..., 5]
    outside = torch.sqrt(lx.clamp(min=0) ** 2 + ly.clamp(min=0) ** 2)
    d2 = outside + torch.maximum(lx, ly).clamp(max=0) - prism[..., 6]
    dz = (p[..., 2] - prism[..., 7]).abs() - prism[..., 8]
    return torch.sqrt(d2.clamp(min=0) ** 2 + dz.clamp(min=0) ** 2) + torch.maximum(d2, dz).clamp(max=0)


def box_sdf_local(p: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Signed distance of points (..., 3) in a box's own frame to the box of half extents (..., 3) [m]."""
    q = p.abs() - half
    return q.clamp(min=0).norm(dim=-1) + q.max(dim=-1).values.clamp(max=0)


def segment_prism_distance(
    p0: torch.Tensor, p1: torch.Tensor, prism: torch.Tensor, rounds: int = 5, samples: int = 17
) -> torch.Tensor:
    """Smallest signed distance from segments to prisms (minimum of :func:`prism_sdf` along the segment).

    The prism SDF is convex, so along a segment it is a convex function f(t), t in [0, 1]. Each
    round samples f at ``samples`` evenly spaced points of the current bracket; for a convex f the
    minimiser lies between the neighbours of the best sample, which become the next bracket (it
    shrinks by ``2 / (samples - 1)``). The SDF is 1-Lipschitz, so the error is at most the final
    bracket times the segment length: 5 rounds of 17 samples give (1/8)^5 = 3e-5 of the length
    (0.014 mm on a 0.45 m link). All samples of a round are one batched evaluation (few kernel launches).

    Args:
        p0, p1: (..., 3) segment end points [m].
        prism: (..., PRISM_DIM) broadcastable prisms.
        rounds, samples: search settings.

    Returns:
        (...) distance [m] (subtract a capsule radius to get the capsule's distance).
    """
    d = p1 - p0
    shape = torch.broadcast_shapes(p0.shape[:-1], prism.shape[:-1])
    lo = torch.zeros(shape, dtype=p0.dtype, device=p0.device)
    width = 1.0
    u = torch.linspace(0.0, 1.0, samples, dtype=p0.dtype, device=p0.device)
    p0e, de, pre = p0[..., None, :], d[..., None, :], prism[..., None, :]
    best = torch.full(shape, BIG, dtype=p0.dtype, device=p0.device)
    for _ in range(rounds):
        t = (lo[..., None] + width * u).clamp(0.0, 1.0)  # (..., samples)
        f = prism_sdf(p0e + t[..., None] * de, pre)
        fmin, i = f.min(dim=-1)
        best = torch.minimum(best, fmin)
        step = width / (samples - 1)
        lo = (lo + (i.to(p0.dtype) - 1.0) * step).clamp(0.0, 1.0)
        width = 2.0 * step
    return best


def segment_point_distance(a: torch.Tensor, b: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Distances (B, C, P) [m] from segments a, b (B, C, 3) to points p (B, P, 3): every segment to
    every point of its batch row (a degenerate segment measures from its point). Cheaper than
    :func:`segment_segment_distance` with point segments, for the many-points case."""
    # Gram form on (B, C, P) tensors, no (B, C, P, 3) temporaries: with the points centred per batch
    # row, |p - a|^2 = |p|^2 - 2 p.a + |a|^2 and (p - a).ab come from one batched product each, and
    # |p - a - t ab|^2 = |p - a|^2 - 2 t (p - a).ab + t^2 |ab|^2 (float32 at workcell scale: within
    # 1 mm at contact, 0.05 mm beyond 5 mm; tests/geometry/test_sdf_torch.py); 4x faster on the CPU
    c = a.mean(1, keepdim=True)  # (B, 1, 3)
    a, b, p = a - c, b - c, p - c
    ab = b - a
    pt = p.transpose(1, 2)  # (B, 3, P)
    ab2 = (ab * ab).sum(-1, keepdim=True)  # (B, C, 1)
    s = torch.baddbmm(-(a * ab).sum(-1, keepdim=True), ab, pt)  # (p - a).ab
    ap2 = torch.baddbmm((a * a).sum(-1, keepdim=True), a, pt, alpha=-2.0) + (p * p).sum(-1)[:, None]
    t = (s / ab2.clamp_min(1e-12)).clamp(0.0, 1.0)
    return (ap2 - t * (2.0 * s - t * ab2)).clamp_min(0.0).sqrt()


def segment_segment_distance(
    p0: torch.Tensor, p1: torch.Tensor, q0: torch.Tensor, q1: torch.Tensor
) -> torch.Tensor:
    """Shortest distance between segments p0-p1 and q0-q1, (..., 3) each -> (...) [m].

    Ericson, Real-Time Collision Detection 5.1.9 (the same as ``robot.capsules.segment_distance``).
    """
    eps = 1e-12
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = (d1 * d1).sum(-1)
    e = (d2 * d2).sum(-1)
    f = (d2 * r).sum(-1)
    c = (d1 * r).sum(-1)
    bb = (d1 * d2).sum(-1)
    den = a * e - bb * bb
    a_s = a.clamp(min=eps)
    e_s = e.clamp(min=eps)
    s = torch.where(den > eps, ((bb * f - c * e) / den.clamp(min=eps)).clamp(0, 1), torch.zeros_like(a))
    t = (bb * s + f) / e_s
    s = torch.where(t < 0, (-c / a_s).clamp(0, 1), torch.where(t > 1, ((bb - c) / a_s).clamp(0, 1), s))
    t = t.clamp(0, 1)
    # degenerate segments (points)
    p_deg, q_deg = a <= eps, e <= eps
    s = torch.where(p_deg, torch.zeros_like(s), s)
    t = torch.where(p_deg & ~q_deg, (f / e_s).clamp(0, 1), t)
    s = torch.where(q_deg & ~p_deg, (-c / a_s).clamp(0, 1), s)
    t = torch.where(q_deg, torch.zeros_like(t), t)
    return ((p0 + d1 * s[..., None]) - (q0 + d2 * t[..., None])).norm(dim=-1)
