"""The culled camera against trimesh ray queries on the same scene; voxels against the numpy voxelizer;
the ESDF grid against direct evaluation; visibility against rays through the voxel centres."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch
import trimesh

from toolaware_core.perception.voxelizer import VoxelGridSpec, voxelize_numpy
from toolaware_core.world import BatchedWorld
from toolaware_core.world.camera import DynamicPrimitives
from toolaware_core.world.costs import scene_sdf
from toolaware_core.world.voxels import scatter_occupancy

from .conftest import SMALL


def _capsule(p0: np.ndarray, p1: np.ndarray, r: float) -> trimesh.Trimesh:
    L = float(np.linalg.norm(p1 - p0))
    if L < 1e-9:
        m = trimesh.creation.icosphere(subdivisions=4, radius=r)
    else:
        m = trimesh.creation.capsule(height=L, radius=r, count=[48, 48])
        T = trimesh.geometry.align_vectors(np.array([0.0, 0.0, 1.0]), (p1 - p0) / L)
        m.apply_transform(T)
    m.apply_translation((p0 + p1) / 2)
    return m


def _prism(row: np.ndarray, cyl: bool) -> trimesh.Trimesh:
    cx, cy, c, s, hx, hy, rr, zc, hz = row
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [cx, cy, zc]
    if cyl:
        return trimesh.creation.cylinder(radius=rr, height=2 * hz, sections=128, transform=T)
    return trimesh.creation.box(extents=[2 * hx, 2 * hy, 2 * hz], transform=T)


def _scene_mesh(w: BatchedWorld, prims: DynamicPrimitives, env: int) -> Any:
    parts = []
    P = {k: v[env].double().numpy() for k, v in prims.__dict__.items()}
    for a, b, r, on in zip(P["cap_p0"], P["cap_p1"], P["cap_r"], P["cap_on"]):
        if on:
            parts.append(_capsule(a, b, float(r)))
    for c, R, h, on in zip(P["box_c"], P["box_R"], P["box_h"], P["box_on"]):
        if on:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, c
            parts.append(trimesh.creation.box(extents=2 * h, transform=T))
    for row, cyl, on in zip(P["prism"], P["prism_cyl"], P["prism_on"]):
        if on:
            parts.append(_prism(row, bool(cyl)))
    for row, cyl in zip(w.fixtures.double().numpy(), w.fixture_cyl.numpy()):
        parts.append(_prism(row, bool(cyl)))
    return trimesh.util.concatenate(parts)


def _first_hits(mesh: Any, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    locs, idx, _ = mesh.ray.intersects_location(np.repeat(o[None], len(d), 0), d, multiple_hits=True)
    t = np.full(len(d), np.inf)
    if len(idx):
        np.minimum.at(t, idx, np.linalg.norm(locs - o, axis=1))
    return t


def _obstacles_everywhere(w: BatchedWorld) -> None:
    """Every env gets the full count of obstacles (so all primitive kinds are cast)."""
    w.obst_on[:] = True
    w.obst_cyl[:, 0], w.obst_cyl[:, -1] = False, True


@pytest.mark.parametrize("cell", ["tiny_workcell", "workcell"])
def test_culled_camera_matches_trimesh(cell: str, request: pytest.FixtureRequest) -> None:
    w = BatchedWorld(request.getfixturevalue(cell), 2, seed=3, config=SMALL)
    _obstacles_everywhere(w)
    cam = w.cameras[0]
    prims = w._primitives(torch.arange(w.num_envs))
    t = cam.cast(prims).reshape(w.num_envs, -1)[:, cam.ray_index].double().numpy()
    o = cam.origin.double().numpy()
    d = cam.dirs_valid.double().numpy()
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for env in range(w.num_envs):
        ref = _first_hits(_scene_mesh(w, prims, env), o, d)
        agree = (np.isfinite(ref) == np.isfinite(t[env])).mean()
        assert agree > 0.99, agree
        both = np.isfinite(ref) & np.isfinite(t[env])
        close = np.abs(ref[both] - t[env][both]) < 2e-3
        assert close.mean() > 0.99, close.mean()  # faceted meshes differ only at grazing rays


def test_voxels_match_numpy_voxelizer(tiny_world: BatchedWorld) -> None:
    w = tiny_world
    cam = w.cameras[0]
    t_clean = cam.cast(w._primitives(torch.arange(w.num_envs)))
    state = w.gen.get_state()
    pts = cam.points(t_clean, w.gen)
    w.gen.set_state(state)
    ok, flat = cam.voxel_indices(t_clean, w.gen)
    occ = scatter_occupancy(flat, ok, w.n_voxels).reshape(w.num_envs, *w.grid_shape).numpy()
    spec = VoxelGridSpec.from_workcell(w.workcell)
    for env in range(w.num_envs):
        p = pts[env].double().numpy()
        ref = voxelize_numpy(p[np.isfinite(p).all(1)], spec)
        assert ref.sum() > 10
        np.testing.assert_array_equal(occ[env], ref)


def test_esdf_grid_matches_direct_evaluation(tiny_world: BatchedWorld) -> None:
    w = tiny_world
    _obstacles_everywhere(w)
    grid = w.esdf_grid(w.obst, w.obst_on)
    c = w.esdf_grid.centres[None].expand(w.num_envs, -1, -1)
    ref = scene_sdf(c, w.obst, w.obst_on, w.fixtures)
    torch.testing.assert_close(grid, ref, atol=1e-6, rtol=0)
    lab = w._compute_labels()
    assert bool(lab.occupancy.any())
    torch.testing.assert_close(lab.occupancy, lab.esdf < w.res * math.sqrt(3) / 2)


def test_every_cell_holding_a_scene_surface_return_is_labelled_occupied(tiny_world: BatchedWorld) -> None:
    """The occupancy label against brute force: noise-free camera returns that lie on an obstacle or
    the table, voxelized; each cell they fall into must be occupied (the old res / 2 label was not)."""
    w = tiny_world
    _obstacles_everywhere(w)
    lab = w._compute_labels()
    cam = w.cameras[0]
    t = cam.cast(w._primitives(torch.arange(w.num_envs))).reshape(w.num_envs, -1)[:, cam.ray_index]
    pts = cam.origin + t[..., None] * cam.dirs_valid  # (N, R, 3), inf where no hit
    pts = torch.where(torch.isfinite(pts), pts, torch.zeros_like(pts))
    on_scene = (scene_sdf(pts, w.obst, w.obst_on, w.fixtures).abs() < 1e-4) & torch.isfinite(t)
    spec = VoxelGridSpec.from_workcell(w.workcell)
    checked = old_missed = 0
    for env in range(w.num_envs):
        p = pts[env][on_scene[env]].double().numpy()
        cells = voxelize_numpy(p, spec).astype(bool)
        checked += int(cells.sum())
        assert lab.occupancy[env].numpy()[cells].all()
        old_missed += int((~(lab.esdf[env] < w.res / 2).numpy()[cells]).sum())
    assert checked > 20
    assert old_missed > 0  # the inscribed-sphere label (res / 2) misses cells the camera marks


def test_visibility_matches_rays_through_voxel_centres(tiny_world: BatchedWorld) -> None:
    w = tiny_world
    cam = w.cameras[0]
    prims = w._primitives(torch.arange(w.num_envs))
    vis = cam.visible(cam.cast(prims)).numpy()
    o = cam.origin.double().numpy()
    centres = w.esdf_grid.centres.double().numpy()
    dist = np.linalg.norm(centres - o, axis=1)
    d = (centres - o) / dist[:, None]
    for env in range(w.num_envs):
        t = _first_hits(_scene_mesh(w, prims, env), o, d)
        ref = (t >= dist - w.res / 2) & cam.voxel_ok.numpy()
        assert (ref == vis[env]).mean() > 0.95  # the nearest grid ray stands in for the centre ray
        assert vis[env].sum() > 0


def test_depth_noise_dropout_and_speckle_follow_the_camera_model(workcell) -> None:  # type: ignore[no-untyped-def]
    import dataclasses

    cam_cfg = dataclasses.replace(workcell.cameras[0], dropout=0.1, speckle=0.05)
    wc = dataclasses.replace(workcell, cameras=(cam_cfg,))
    w = BatchedWorld(wc, 1, seed=0, config=SMALL)
    cam = w.cameras[0]
    R = cam.n_rays
    t = torch.full((200, cam.n_tiles * cam.dirs.shape[1]), 1.5)  # every ray hits at 1.5 m
    tn, ret = cam._returns(t.reshape(200, cam.n_tiles, -1), torch.Generator().manual_seed(0))
    z = tn * cam.dz_valid
    z_true = 1.5 * cam.dz_valid
    frac_ret = ret.float().mean().item()
    assert abs(frac_ret - 0.9) < 0.01  # dropout 10 %; speckle returns stay returns
    err = (z - z_true)[ret]
    sigma = cam_cfg.noise_base_m + cam_cfg.noise_quadratic * z_true**2
    inlier = (err.abs() < 6 * sigma.max()).float().mean().item()
    assert abs(inlier - 0.85 / 0.9) < 0.01  # 5 % of all rays are speckle, uniform in range
    normed = ((z - z_true) / sigma)[ret & ((z - z_true).abs() < 6 * sigma)]
    assert abs(normed.std().item() - 1.0) < 0.02 and abs(normed.mean().item()) < 0.02
    assert R > 0
