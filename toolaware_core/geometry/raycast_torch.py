"""Ray-primitive intersection, batched in torch: the first hit distance along each ray.

Every function takes ray origins ``ro`` (..., 3) and unit directions ``rd`` (..., 3) [m] and
broadcastable primitive parameters, and returns the ray parameter ``t`` (...) [m] of the first
intersection in front of the origin, or ``+inf`` where the ray misses. Origins inside a primitive
return ``+inf`` too (a camera is never inside geometry). Primitive packing follows
:mod:`toolaware_core.geometry.sdf_torch`.
"""

from __future__ import annotations

import torch

INF = float("inf")

_EPS = 1e-9


def _safe_inv(d: torch.Tensor) -> torch.Tensor:
    """1 / d with tiny components replaced by +-1e9 (slab tests stay finite, no 0 * inf = NaN)."""
    d = torch.where(d.abs() < _EPS, torch.full_like(d, _EPS), d)
    return 1.0 / d


def _slab(o: torch.Tensor, inv: torch.Tensor, half: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Entry and exit t of a ray with the slabs |x_i| <= half_i (last axis = coordinates)."""
    t1 = (-half - o) * inv
    t2 = (half - o) * inv
    return torch.minimum(t1, t2).max(dim=-1).values, torch.maximum(t1, t2).min(dim=-1).values


def _first(t_in: torch.Tensor, t_out: torch.Tensor) -> torch.Tensor:
    hit = (t_in <= t_out) & (t_in > 0)
    return torch.where(hit, t_in, torch.full_like(t_in, INF))


def ray_box_local(ro: torch.Tensor, rd: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """First hit with an axis-aligned box centred at the origin of the rays' frame (half extents (..., 3))."""
    t_in, t_out = _slab(ro, _safe_inv(rd), half)
    return _first(t_in, t_out)


def ray_obb(
    ro: torch.Tensor, rd: torch.Tensor, centre: torch.Tensor, R: torch.Tensor, half: torch.Tensor
) -> torch.Tensor:
    """First hit with oriented boxes: centre (..., 3), rotation R (..., 3, 3) (box axes in world), half (..., 3)."""
    o = torch.einsum("...ji,...j->...i", R, ro - centre)
    d = torch.einsum("...ji,...j->...i", R, rd)
    return ray_box_local(o, d, half)


def ray_capsule(
    ro: torch.Tensor, rd: torch.Tensor, pa: torch.Tensor, pb: torch.Tensor, r: torch.Tensor
) -> torch.Tensor:
    """First hit with capsules (segment pa-pb (..., 3), radius r (...)); I. Quilez's capIntersect.

    The ray meets the capsule only if it meets its infinite cylinder; where that hit lies beyond an
    end of the segment, the first hit is on that end's sphere.
    """
    ba = pb - pa
    oa = ro - pa
    return _capsule_from_dots(
        (ba * rd).sum(-1), (oa * rd).sum(-1), (ba * ba).sum(-1), (ba * oa).sum(-1), (oa * oa).sum(-1), r
    )


def ray_capsule_fan(
    ro: torch.Tensor, rd: torch.Tensor, pa: torch.Tensor, pb: torch.Tensor, r: torch.Tensor
) -> torch.Tensor:
    """:func:`ray_capsule` for K capsules against a fan of S rays from one origin (a camera).

    Args:
        ro: (3,) common origin; rd: (K, S, 3) unit directions; pa, pb: (K, 3); r: (K,).

    Returns:
        (K, S) hit distances [m].
    """
    ba = pb - pa
    oa = ro - pa
    dots = torch.bmm(rd, torch.stack([ba, oa], -1))  # (K, S, 2): one matrix product for both
    per = lambda x: x[:, None]  # noqa: E731
    return _capsule_from_dots(
        dots[..., 0],
        dots[..., 1],
        per((ba * ba).sum(-1)),
        per((ba * oa).sum(-1)),
        per((oa * oa).sum(-1)),
        per(r),
    )


def _capsule_from_dots(
    bard: torch.Tensor,
    rdoa: torch.Tensor,
    baba: torch.Tensor,
    baoa: torch.Tensor,
    oaoa: torch.Tensor,
    r: torch.Tensor,
) -> torch.Tensor:
    rr = r * r
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    c = baba * oaoa - baoa * baoa - rr * baba
    h = b * b - a * c
    t = (-b - torch.sqrt(h.clamp(min=0))) / a.clamp(min=1e-12)
    y = baoa + t * bard
    body = (y > 0) & (y < baba)
    # cap sphere at pa (y <= 0) or pb (y >= baba): oc = oa or oa - ba
    far = y >= baba
    bs = torch.where(far, rdoa - bard, rdoa)
    cs = torch.where(far, oaoa - 2 * baoa + baba, oaoa) - rr
    hs = bs * bs - cs
    ts = -bs - torch.sqrt(hs.clamp(min=0))
    t = torch.where(body, t, ts)
    ok = torch.where(body, h >= 0, hs >= 0) & (t > 0)
    return torch.where(ok, t, torch.full_like(t, INF))


def ray_prism(ro: torch.Tensor, rd: torch.Tensor, prism: torch.Tensor, is_cyl: torch.Tensor) -> torch.Tensor:
    """First hit with upright prisms (packed as in ``sdf_torch``): boxes (rr = 0) or cylinders (hx = hy = 0).

    Args:
        ro, rd: (..., 3) rays.
        prism: (..., PRISM_DIM) packed prisms.
        is_cyl: (...) bool, True where the prism is a cylinder (the footprint is a disc of radius rr).
    """
    dx = ro[..., 0] - prism[..., 0]
    dy = ro[..., 1] - prism[..., 1]
    c, s = prism[..., 2], prism[..., 3]
    ox, oy = c * dx + s * dy, -s * dx + c * dy
    vx, vy = c * rd[..., 0] + s * rd[..., 1], -s * rd[..., 0] + c * rd[..., 1]
    oz = ro[..., 2] - prism[..., 7]
    o = torch.stack([ox, oy, oz], dim=-1)
    inv = _safe_inv(torch.stack([vx, vy, rd[..., 2]], dim=-1))
    half = torch.stack([prism[..., 4], prism[..., 5], prism[..., 8]], dim=-1)
    box_in, box_out = _slab(o, inv, half)
    # infinite vertical cylinder of radius rr, intersected with the z slab
    a = (vx * vx + vy * vy).clamp(min=1e-12)
    b = ox * vx + oy * vy
    cc = ox * ox + oy * oy - prism[..., 6] ** 2
    h = b * b - a * cc
    sq = torch.sqrt(h.clamp(min=0))
    z_in, z_out = _slab(oz[..., None], inv[..., 2:], prism[..., 8:9])
    cyl_in = torch.maximum((-b - sq) / a, z_in)
    cyl_out = torch.minimum((-b + sq) / a, z_out)
    cyl_out = torch.where(h >= 0, cyl_out, torch.full_like(cyl_out, -INF))
    return _first(torch.where(is_cyl, cyl_in, box_in), torch.where(is_cyl, cyl_out, box_out))
