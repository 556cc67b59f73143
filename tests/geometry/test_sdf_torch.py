"""Torch SDFs against independent references: trimesh closest points, dense sampling, the numpy segment distance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from toolaware_core.geometry.sdf_torch import prism_sdf, segment_prism_distance, segment_segment_distance
from toolaware_core.robot.capsules import segment_distance

PRISMS = {
    # name: (cx, cy, yaw, hx, hy, rr, zc, hz)
    "box": (0.4, -0.1, 0.7, 0.08, 0.05, 0.0, 0.2, 0.2),
    "cylinder": (0.5, 0.2, 0.0, 0.0, 0.0, 0.06, 0.15, 0.15),
}


def _packed(name: str) -> torch.Tensor:
    cx, cy, yaw, hx, hy, rr, zc, hz = PRISMS[name]
    return torch.tensor([cx, cy, math.cos(yaw), math.sin(yaw), hx, hy, rr, zc, hz], dtype=torch.float64)


def _mesh(name: str) -> trimesh.Trimesh:
    cx, cy, yaw, hx, hy, rr, zc, hz = PRISMS[name]
    T = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    T[:3, 3] = [cx, cy, zc]
    if name == "box":
        return trimesh.creation.box(extents=[2 * hx, 2 * hy, 2 * hz], transform=T)
    return trimesh.creation.cylinder(radius=rr, height=2 * hz, sections=512, transform=T)


@pytest.mark.parametrize("name", list(PRISMS))
def test_prism_sdf_matches_trimesh(name: str) -> None:
    mesh = _mesh(name)
    rng = np.random.default_rng(0)
    lo, hi = mesh.bounds
    pts = rng.uniform(lo - 0.1, hi + 0.1, size=(400, 3))
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
    ref = np.where(mesh.contains(pts), -dist, dist)
    got = prism_sdf(torch.from_numpy(pts), _packed(name)).numpy()
    tol = 1e-9 if name == "box" else 2e-5  # the cylinder mesh is faceted (512 sections)
    np.testing.assert_allclose(got, ref, atol=tol)


@pytest.mark.parametrize("name", list(PRISMS))
def test_segment_distance_matches_dense_sampling(name: str) -> None:
    rng = np.random.default_rng(1)
    prism = _packed(name)
    p0 = torch.from_numpy(rng.uniform([0.1, -0.4, -0.1], [0.8, 0.5, 0.6], size=(300, 3)))
    p1 = p0 + torch.from_numpy(rng.normal(size=(300, 3)) * 0.2)
    got = segment_prism_distance(p0, p1, prism)
    t = torch.linspace(0, 1, 20001, dtype=torch.float64)
    pts = p0[:, None] + t[None, :, None] * (p1 - p0)[:, None]
    ref = prism_sdf(pts, prism).min(dim=1).values
    length = (p1 - p0).norm(dim=-1)
    assert bool((got >= ref - 1e-12 - length / 20000).all())  # never below the sampled minimum
    assert float((got - ref).max()) < 3e-5 * float(length.max()) + 1e-9


def test_segment_segment_distance_matches_numpy_reference() -> None:
    rng = np.random.default_rng(2)
    a = rng.normal(size=(500, 4, 3))
    a[:50, 1] = a[:50, 0]  # degenerate first segments (points)
    a[50:100, 3] = a[50:100, 2]
    a[100:150, 1] = a[100:150, 0] + 1e-3 * (a[100:150, 3] - a[100:150, 2])  # near-parallel
    got = segment_segment_distance(*(torch.from_numpy(a[:, i]) for i in range(4))).numpy()
    ref = np.array([segment_distance(*r) for r in a])
    np.testing.assert_allclose(got, ref, atol=1e-9)


def test_segment_point_distance_matches_the_numpy_reference() -> None:
    """The Gram-form point-segment distance against the numpy segment distance (a point as a
    degenerate segment), in float32 at workcell scale: random points, points on the segments, and a
    degenerate segment."""
    from toolaware_core.geometry.sdf_torch import segment_point_distance

    rng = np.random.default_rng(4)
    B, C, P = 3, 4, 60
    a = rng.uniform(-0.5, 1.0, (B, C, 3))
    b = a + rng.normal(0, 0.2, (B, C, 3))
    b[0, 0] = a[0, 0]  # a point
    p = rng.uniform(-0.6, 1.1, (B, P, 3))
    u = rng.uniform(0, 1, (B, 10, 1))
    p[:, :10] = a[:, 1:2] + u * (b[:, 1:2] - a[:, 1:2])  # on segment 1
    got = segment_point_distance(*(torch.tensor(x, dtype=torch.float32) for x in (a, b, p))).numpy()
    ref = np.array(
        [
            [[segment_distance(a[i, c], b[i, c], p[i, k], p[i, k]) for k in range(P)] for c in range(C)]
            for i in range(B)
        ]
    )
    off = ref > 0.005
    np.testing.assert_allclose(got[off], ref[off], atol=5e-5, rtol=0)
    np.testing.assert_allclose(got[~off], ref[~off], atol=1e-3, rtol=0)  # at contact: under a millimetre
    assert (~off).sum() >= 3 * 10
