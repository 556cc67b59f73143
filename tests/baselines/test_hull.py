"""Convex-hull perception: hull planes vs scipy / brute force, robot filtering, clustering, tracking."""

from __future__ import annotations

import numpy as np
import torch

from toolaware_core.baselines.field import PerceptionInput
from toolaware_core.baselines.hull import (
    HullField,
    cluster_points,
    hull_distance,
    hull_planes,
    point_segment_distance,
)
from toolaware_core.robot import load_chain


def test_hull_planes_contain_points_and_match_cube_distance() -> None:
    rng = np.random.default_rng(1)
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    pts = np.concatenate([cube, rng.uniform(0, 1, (50, 3))])
    planes = hull_planes(pts)
    assert planes is not None
    d_pts = hull_distance(planes, torch.as_tensor(pts)).numpy()
    assert np.all(d_pts <= 1e-6)  # every input point inside or on the hull
    q = torch.tensor([[0.5, 0.5, 1.5], [0.5, 0.5, 0.4], [-0.25, 0.5, 0.5]], dtype=torch.float64)
    np.testing.assert_allclose(hull_distance(planes, q).numpy(), [0.5, -0.4, 0.25], atol=1e-6)


def test_point_segment_distance_brute_force() -> None:
    rng = np.random.default_rng(2)
    p = rng.normal(size=(20, 3))
    a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    d = point_segment_distance(p, a, b)
    t = np.linspace(0, 1, 20001)
    for s in range(3):
        seg = a[s] + t[:, None] * (b[s] - a[s])
        brute = np.linalg.norm(p[:, None] - seg[None], axis=-1).min(axis=1)
        np.testing.assert_allclose(d[:, s], brute, atol=2e-4)


def test_clusters_separate_two_blobs() -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform(0, 0.1, (100, 3))
    b = rng.uniform(0, 0.1, (100, 3)) + [0.5, 0, 0]
    cl = cluster_points(np.concatenate([a, b, [[0.25, 0.0, 0.0]]]), 0.03, 10)
    assert sorted(len(c) for c in cl) == [100, 100]


def test_field_removes_robot_points_and_tracks_obstacle(workcell) -> None:  # noqa: ANN001
    chain = load_chain(workcell)
    field = HullField(workcell, chain)
    q = chain.q_home
    seg = chain.capsule_segments(q)
    rng = np.random.default_rng(4)
    t = rng.uniform(0, 1, (2000, 1))
    robot_pts = (seg[3, 0] + t * (seg[3, 1] - seg[3, 0])) + rng.normal(scale=0.02, size=(2000, 3))
    box = np.array([0.6, 0.3, 0.2]) + rng.uniform(-0.05, 0.05, (800, 3))
    table = np.column_stack([rng.uniform(0.3, 0.7, 500), rng.uniform(-0.4, 0.4, 500), np.zeros(500)])
    obst = field.obstacle_points(np.concatenate([robot_pts, box, table]), q, None)
    assert len(obst) == 800  # robot and table removed, the box kept
    for k in range(10):
        v = np.array([0.0, -0.2, 0.0])
        field.update(PerceptionInput(q=q, stamp=0.04 * k, points=box + v * 0.04 * k))
    assert len(field.tracks) == 1
    np.testing.assert_allclose(field.tracks[0].kf.velocity, [0.0, -0.2, 0.0], atol=0.03)
    centre = torch.tensor([[0.6, 0.3 - 0.2 * 0.36, 0.2]])
    assert field.distance(centre).item() < -0.02  # inside the tracked hull
    assert field.distance(torch.tensor([[0.6, 0.3, 0.45]])).item() > 0.15


def test_numpy_labels_equal_scipy() -> None:
    from scipy import ndimage

    from toolaware_core.baselines.hull import _label26_numpy

    rng = np.random.default_rng(3)
    for density in (0.1, 0.3, 0.5):
        grid = rng.random((12, 9, 7)) < density
        ref, n = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
        got, m = _label26_numpy(grid)
        assert m == n and np.array_equal(got, ref)


def test_kdop_planes_contain_the_points(monkeypatch) -> None:  # noqa: ANN001
    import toolaware_core.baselines.hull as hull

    monkeypatch.setattr(hull, "HULL_BACKEND", "kdop64")
    pts = np.random.default_rng(0).normal(size=(300, 3)) * [0.05, 0.1, 0.2]
    planes = hull.hull_planes(pts)
    assert planes is not None and planes.shape == (64, 4)
    d = hull.hull_distance(planes, torch.as_tensor(pts))
    assert float(d.max()) <= 1e-9  # every point inside (or on) the polytope
    far = torch.as_tensor(np.random.default_rng(1).uniform(-0.4, 0.4, (2000, 3)))
    nearest = torch.cdist(far, torch.as_tensor(pts)).min(dim=1).values
    d_far = hull.hull_distance(planes, far)
    assert bool((d_far <= nearest + 1e-9).all())  # a lower bound of the distance to the points, as qhull's
    monkeypatch.setattr(hull, "HULL_BACKEND", "qhull")
    exact = hull.hull_distance(hull.hull_planes(pts), far)
    near = (exact > 0) & (exact < 0.1)  # where the planners look (margins of 5-10 cm)
    assert float((d_far - exact)[near].abs().mean()) < 0.02


def test_batched_track_distance_equals_per_track(workcell) -> None:  # noqa: ANN001
    from toolaware_core.baselines.hull import HullField, Track, hull_distance, hull_planes
    from toolaware_core.baselines.kalman import CentroidKalman
    from toolaware_core.baselines.shapes import union_sdf
    from toolaware_core.robot import load_chain

    f = HullField(workcell, load_chain(workcell))
    rng = np.random.default_rng(1)
    for k, centre in enumerate(([0.5, 0.1, 0.3], [0.4, -0.3, 0.2])):
        pts = rng.normal(size=(50 + 30 * k, 3)) * 0.04 + centre
        pl = hull_planes(pts)
        cen = pts.mean(axis=0)
        rel = pl.copy()
        rel[:, 3] = pl[:, 3] + pl[:, :3] @ cen
        f.tracks.append(Track(CentroidKalman(cen, 0.0, f.cfg.kalman), rel))
    p = torch.as_tensor(rng.uniform(-0.2, 0.8, (200, 3)))
    ref = union_sdf(f.fixtures, p)
    for tr in f.tracks:
        cen_t = torch.as_tensor(tr.kf.position)
        ref = torch.minimum(ref, hull_distance(tr.planes_rel, p - cen_t) - f.cfg.inflate)
    torch.testing.assert_close(f.distance(p), ref, atol=1e-9, rtol=0)
