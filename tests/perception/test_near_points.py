"""Obstacle returns next to the robot: the robot model's filter, checked by brute force and in the world."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.sdf_torch import segment_point_distance
from toolaware_core.perception.near_points import NearPointsConfig, near_obstacle_points
from toolaware_core.workcell import Workcell
from toolaware_core.world import BatchedWorld, WorldConfig
from toolaware_core.world import costs as C


def _brute(points, a, b, r, T, size, offset, fixtures, cfg):  # type: ignore[no-untyped-def]
    """Reference in float64 numpy, one point at a time: the kept points, nearest first."""
    out = []
    for n in range(points.shape[0]):
        rows = []
        for p in points[n]:
            if not np.isfinite(p).all():
                continue
            d_body = np.inf
            for c in range(a.shape[1]):
                ab = b[n, c] - a[n, c]
                t = np.clip(np.dot(p - a[n, c], ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
                d_body = min(d_body, np.linalg.norm(p - a[n, c] - t * ab) - r[c])
            local = T[n, :3, :3].T @ (p - T[n, :3, 3]) - offset[n]
            q = np.abs(local) - size[n] / 2
            d_tool = np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0.0)
            d_fix = np.inf
            for f in fixtures:  # axis-aligned box prisms (yaw 0) in these fixtures
                cx, cy, _, _, hx, hy, rr, cz, hz = f
                lx, ly = abs(p[0] - cx) - hx, abs(p[1] - cy) - hy
                d2 = np.hypot(max(lx, 0), max(ly, 0)) + min(max(lx, ly), 0) - rr
                dz = abs(p[2] - cz) - hz
                d_fix = min(d_fix, np.hypot(max(d2, 0), max(dz, 0)) + min(max(d2, dz), 0))
            key = min(d_body, d_tool)
            if d_body > cfg.robot_margin_m and d_tool > cfg.robot_margin_m and d_fix > cfg.fixture_margin_m:
                if key < cfg.radius_m:
                    rows.append((key, p))
        rows.sort(key=lambda kp: kp[0])
        if cfg.min_neighbours:  # the speckle check among the 2 * count nearest candidates
            pool = [p for _, p in rows[: 2 * cfg.count]]
            rows = [
                (0.0, p)
                for p in pool
                if sum(np.linalg.norm(p - o) < cfg.neighbour_m for o in pool) - 1 >= cfg.min_neighbours
            ]
        out.append([p for _, p in rows[: cfg.count]])
    return out


@pytest.mark.parametrize(
    ("min_neighbours", "one_env_chunks"), [(0, False), (1, False), (2, False), (2, True)]
)
def test_filter_against_brute_force(
    min_neighbours: int, one_env_chunks: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if one_env_chunks:  # every env its own chunk of point-capsule pairs
        import toolaware_core.perception.near_points as near_points

        monkeypatch.setattr(near_points, "PAIR_CHUNK_CPU", 1)
    g = torch.Generator().manual_seed(0)
    N, P, Cn = 3, 400, 4
    a = torch.rand(N, Cn, 3, generator=g) * 0.4
    b = a + 0.2 * torch.randn(N, Cn, 3, generator=g)
    r = torch.tensor([0.05, 0.04, 0.06, 0.03])
    ang = torch.rand(N, generator=g) * 3.0
    T = torch.eye(4).repeat(N, 1, 1)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = ang.cos(), -ang.sin(), ang.sin(), ang.cos()
    T[:, :3, 3] = torch.rand(N, 3, generator=g) * 0.4
    size = 0.05 + 0.1 * torch.rand(N, 3, generator=g)
    offset = 0.05 * torch.randn(N, 3, generator=g)
    points = torch.rand(N, P, 3, generator=g) * 0.8 - 0.2
    points[:, :50] = a[:, :1] + 0.04 * torch.randn(N, 50, 3, generator=g)  # many next to the first capsule
    points[0, 5] = float("inf")  # no return
    points[1, 7] = float("nan")
    fixtures = torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.5, 0.5, 0.0, -0.05, 0.05]])  # a slab below z = 0
    cfg = NearPointsConfig(
        count=20, robot_margin_m=0.02, fixture_margin_m=0.02, radius_m=0.15, min_neighbours=min_neighbours
    )
    got = near_obstacle_points(points, a, b, r, T, size, offset, fixtures, cfg)
    assert got.shape == (N, 20, 3)
    ref = _brute(*(x.double().numpy() for x in (points, a, b, r, T, size, offset, fixtures)), cfg)
    for n in range(N):
        seen = torch.isfinite(got[n]).all(-1)
        assert int(seen.sum()) == len(ref[n]) > 0
        assert seen[: len(ref[n])].all()  # the kept points come first
        np.testing.assert_allclose(got[n, : len(ref[n])].double().numpy(), np.array(ref[n]), atol=1e-6)


def test_config_is_checked() -> None:
    for bad in (
        {"count": 0},
        {"robot_margin_m": -0.01},
        {"radius_m": 0.01},
        {"fixture_margin_m": float("nan")},
        {"min_neighbours": -1},
        {"neighbour_m": 0.0},
        {"cloud_points_max": 0},
    ):
        with pytest.raises(ToolawareError):
            NearPointsConfig(**bad)  # type: ignore[arg-type]


def test_world_near_points_are_obstacle_surface_points(tiny_workcell: Workcell) -> None:
    """In the batched world the kept returns lie on obstacle surfaces (within the camera noise) and
    outside the robot's margin, and turning them on leaves the voxels (the same noise draw) unchanged."""
    cams = tuple(dataclasses.replace(c, speckle=0.0) for c in tiny_workcell.cameras)
    wc = dataclasses.replace(tiny_workcell, cameras=cams)
    npc = NearPointsConfig(count=32, radius_m=0.4)
    w0 = BatchedWorld(wc, 6, seed=2, config=WorldConfig(target_pool=64, labels=False))
    w1 = BatchedWorld(wc, 6, seed=2, config=WorldConfig(target_pool=64, labels=False, near_points=npc))
    w0.reset(2)
    o = w1.reset(2)
    assert o.near_points.shape == (6, 32, 3)
    kept = 0
    for _ in range(12):
        q = w1.nominal_action()
        s0, s1 = w0.step(q), w1.step(q)
        assert torch.equal(s0.obs.voxels, s1.obs.voxels)
        p = s1.obs.near_points
        ok = torch.isfinite(p).all(-1)
        if not s1.obs.new_frame.all() or not ok.any():
            continue
        p0 = torch.where(ok[..., None], p, torch.zeros_like(p))
        sd = C.scene_sdf(p0, w1.obst, w1.obst_on, w1.fixtures[:0])  # the obstacles alone
        assert sd[ok].abs().max() < 0.03  # on an obstacle's surface, to the camera's noise
        a, b, _ = w1.capsules_at(w1.q)
        d = (segment_point_distance(a, b, p0) - w1.cap_r[None, :, None]).amin(1)
        assert (d[ok] > npc.robot_margin_m).all()
        kept += int(ok.sum())
    assert kept > 0
