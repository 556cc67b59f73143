"""Ray-primitive intersection, batched in torch: the first hit along each ray.

The camera casts fans of rays from one origin, so the kernels take the ray directions as three
component planes ``dx, dy, dz`` (K, S) (K ray groups of S rays) and per-group primitive parameters
(K, ...), and return the **inverse** first-hit distance ``s = 1 / t`` (K, S) [1/m], 0 where the ray
misses. Inverse depth makes "nearest hit" a ``max`` and "miss" a 0 that needs no branch: the kernels
use only arithmetic, ``clamp`` and multiplication by hit masks, because masked selects
(``torch.where``) cost about ten times an arithmetic op on the CPU (and square roots of negative
numbers, NaN, take a slow path: discriminants are clamped and tested instead). Origins inside a primitive give 0 (a camera is never inside geometry).

:func:`first_hit` wraps the kernels for arbitrary rays and returns ``t`` [m] (``inf`` on a miss).
Primitive packing follows :mod:`toolaware_core.geometry.sdf_torch`.
"""

from __future__ import annotations

import torch

from toolaware_core.geometry.sdf_torch import PRISM_DIM


def _inv(t: torch.Tensor) -> torch.Tensor:
    """1 / t for hits in front (t > 0), else 0 (t <= 0, NaN or inf)."""
    return torch.nan_to_num(1.0 / t, nan=0.0, posinf=0.0).clamp(min=0.0)


def _col(x: torch.Tensor, i: int) -> torch.Tensor:
    return x[:, i : i + 1]


def _slab_axis(o: torch.Tensor, d: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Entry and exit t of the slab |x| <= h for x = o + t d (fmin/fmax ignore 0 * inf = NaN)."""
    inv = 1.0 / d
    t1 = (-h - o) * inv
    t2 = (h - o) * inv
    return torch.fmin(t1, t2), torch.fmax(t1, t2)


def _box_local(
    ox: torch.Tensor, oy: torch.Tensor, oz: torch.Tensor, vx: torch.Tensor, vy: torch.Tensor, vz: torch.Tensor,
    hx: torch.Tensor, hy: torch.Tensor, hz: torch.Tensor,
) -> torch.Tensor:  # fmt: skip
    ax, bx = _slab_axis(ox, vx, hx)
    ay, by = _slab_axis(oy, vy, hy)
    az, bz = _slab_axis(oz, vz, hz)
    t_in = torch.fmax(torch.fmax(ax, ay), az)
    t_out = torch.fmin(torch.fmin(bx, by), bz)
    return _inv(t_in) * (t_in <= t_out)


def fan_capsule(
    o: torch.Tensor, dx: torch.Tensor, dy: torch.Tensor, dz: torch.Tensor,
    pa: torch.Tensor, pb: torch.Tensor, r: torch.Tensor,
) -> torch.Tensor:  # fmt: skip
    """Inverse first-hit distance (K, S) of ray fans from origin ``o`` (3,) with capsules pa-pb (K, 3), r (K,).

    The capsule is the union of its lateral cylinder (hit points with 0 < y < |ba|^2 along the axis)
    and its two end spheres; the first hit of a union is the nearest of the parts' first hits
    (after I. Quilez's capIntersect).
    """
    ba = pb - pa
    oa = o - pa
    bx, by, bz = _col(ba, 0), _col(ba, 1), _col(ba, 2)
    bard = dx * bx + dy * by + dz * bz
    rdoa = dx * _col(oa, 0) + dy * _col(oa, 1) + dz * _col(oa, 2)
    baba = (ba * ba).sum(-1, keepdim=True)
    baoa = (ba * oa).sum(-1, keepdim=True)
    oaoa = (oa * oa).sum(-1, keepdim=True)
    rr = (r * r)[:, None]
    c = baba * oaoa - baoa * baoa - rr * baba
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    h = b * b - a * c
    t = (-b - torch.sqrt(h.clamp(min=0))) / a
    y = baoa + t * bard
    s = _inv(t) * ((h >= 0) & (y > 0) & (y < baba))
    ha = rdoa * rdoa - (oaoa - rr)
    ta = -rdoa - torch.sqrt(ha.clamp(min=0))
    bs = rdoa - bard
    hb = bs * bs - (oaoa - 2 * baoa + baba - rr)
    tb = -bs - torch.sqrt(hb.clamp(min=0))
    return torch.maximum(s, torch.maximum(_inv(ta) * (ha >= 0), _inv(tb) * (hb >= 0)))


def fan_obb(
    o: torch.Tensor, dx: torch.Tensor, dy: torch.Tensor, dz: torch.Tensor,
    centre: torch.Tensor, R: torch.Tensor, half: torch.Tensor,
) -> torch.Tensor:  # fmt: skip
    """Inverse first-hit distance (K, S) with oriented boxes: centre (K, 3), R (K, 3, 3) (box axes as
    columns, world frame), half extents (K, 3)."""
    ol = ((o - centre)[:, :, None] * R).sum(1)  # R^T (o - c): (K, 3)
    v = [dx * R[:, 0, i : i + 1] + dy * R[:, 1, i : i + 1] + dz * R[:, 2, i : i + 1] for i in range(3)]
    return _box_local(
        _col(ol, 0), _col(ol, 1), _col(ol, 2), v[0], v[1], v[2], _col(half, 0), _col(half, 1), _col(half, 2)
    )


def fan_prism_box(
    o: torch.Tensor, dx: torch.Tensor, dy: torch.Tensor, dz: torch.Tensor, prism: torch.Tensor
) -> torch.Tensor:
    """Inverse first-hit distance (K, S) with upright box prisms (K, PRISM_DIM) (``rr`` = 0)."""
    c, s = _col(prism, 2), _col(prism, 3)
    ex, ey = o[0] - _col(prism, 0), o[1] - _col(prism, 1)
    ox, oy, oz = c * ex + s * ey, -s * ex + c * ey, o[2] - _col(prism, 7)
    vx, vy = c * dx + s * dy, c * dy - s * dx
    return _box_local(ox, oy, oz, vx, vy, dz, _col(prism, 4), _col(prism, 5), _col(prism, 8))


def fan_prism_cylinder(
    o: torch.Tensor, dx: torch.Tensor, dy: torch.Tensor, dz: torch.Tensor, prism: torch.Tensor
) -> torch.Tensor:
    """Inverse first-hit distance (K, S) with upright cylinders (K, PRISM_DIM) (radius ``rr``, hx = hy = 0)."""
    ox, oy = o[0] - _col(prism, 0), o[1] - _col(prism, 1)
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    cc = ox * ox + oy * oy - _col(prism, 6) ** 2
    h = b * b - a * cc  # < 0: misses the infinite cylinder
    sq = torch.sqrt(h.clamp(min=0))
    z_in, z_out = _slab_axis(o[2] - _col(prism, 7), dz, _col(prism, 8))
    t_in = torch.fmax((-b - sq) / a, z_in)
    t_out = torch.fmin((-b + sq) / a, z_out)
    return _inv(t_in) * ((t_in <= t_out) & (h >= 0))


def first_hit(
    ro: torch.Tensor,
    rd: torch.Tensor,
    *,
    capsule: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    obb: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    prism: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """First-hit distance [m] (``inf``: miss) of rays from ``ro`` (3,) along ``rd`` (R, 3) with a scene.

    Args:
        capsule: (p0 (C, 3), p1 (C, 3), radius (C,)).
        obb: (centre (B, 3), R (B, 3, 3), half (B, 3)).
        prism: (prisms (M, PRISM_DIM), is_cylinder (M,) bool).

    Returns:
        (R,) distances.
    """
    s = torch.zeros(rd.shape[0], dtype=rd.dtype, device=rd.device)
    planes = [rd[None, :, i] for i in range(3)]

    def fan(k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return planes[0].expand(k, -1), planes[1].expand(k, -1), planes[2].expand(k, -1)

    if capsule is not None and capsule[0].shape[0]:
        p0, p1, r = capsule
        s = torch.maximum(s, fan_capsule(ro, *fan(p0.shape[0]), p0, p1, r).amax(0))
    if obb is not None and obb[0].shape[0]:
        c, R, h = obb
        s = torch.maximum(s, fan_obb(ro, *fan(c.shape[0]), c, R, h).amax(0))
    if prism is not None and prism[0].shape[0]:
        pr, cyl = prism
        pr = pr.reshape(-1, PRISM_DIM)
        if bool((~cyl).any()):
            s = torch.maximum(s, fan_prism_box(ro, *fan(int((~cyl).sum())), pr[~cyl]).amax(0))
        if bool(cyl.any()):
            s = torch.maximum(s, fan_prism_cylinder(ro, *fan(int(cyl.sum())), pr[cyl]).amax(0))
    return 1.0 / s
