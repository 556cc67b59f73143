"""Voxelizers (numpy, torch, warp; points and depth images) against a brute-force reference."""

from __future__ import annotations

import numpy as np
import pytest

from toolaware_core.geometry.transforms import make_transform
from toolaware_core.perception.voxelizer import (
    DepthVoxelizer,
    VoxelGridSpec,
    Voxelizer,
    depth_to_points,
    voxelize_numpy,
)
from toolaware_core.workcell import Workcell


def _brute(points: np.ndarray, spec: VoxelGridSpec) -> np.ndarray:
    """Loop over voxels: occupied if a point lies in the voxel's box (local frame)."""
    g = np.zeros(spec.shape, np.float32)
    Tinv = np.linalg.inv(spec.T_world_workspace)
    loc = points.astype(np.float64) @ Tinv[:3, :3].T + Tinv[:3, 3] + np.asarray(spec.size) / 2
    for i in range(spec.shape[0]):
        for j in range(spec.shape[1]):
            for k in range(spec.shape[2]):
                lo = np.array([i, j, k]) * spec.resolution
                inside = np.all((loc >= lo) & (loc < lo + spec.resolution), axis=1)
                g[i, j, k] = float(inside.any())
    return g


@pytest.fixture
def rotated_spec(tiny_workcell: Workcell) -> VoxelGridSpec:
    s = VoxelGridSpec.from_workcell(tiny_workcell)
    return VoxelGridSpec(make_transform((0.5, 0.05, 0.3), (0.1, -0.2, 0.3)), s.size, s.resolution, s.shape)


@pytest.mark.parametrize("backend", ["numpy", "torch", "warp"])
def test_points_backends_match_brute_force(rotated_spec: VoxelGridSpec, backend: str) -> None:
    rng = np.random.default_rng(1)
    pts = rng.uniform([-0.2, -0.8, -0.3], [1.2, 0.8, 0.9], (3000, 3)).astype(np.float32)
    pts[::97] = np.nan
    pts[5] = [np.inf, 0.0, 0.0]
    ref = _brute(pts[np.all(np.isfinite(pts), axis=1)], rotated_spec)
    v = Voxelizer(rotated_spec, backend)  # type: ignore[arg-type]
    g = v(pts)
    np.testing.assert_array_equal(g, ref)
    assert v.last_nonfinite == len(pts[::97]) + 1
    assert 0 < ref.sum() < ref.size
    np.testing.assert_array_equal(Voxelizer(rotated_spec, backend, min_points=1)(np.zeros((0, 3))), 0)  # type: ignore[arg-type]


def test_min_points_counts(rotated_spec: VoxelGridSpec) -> None:
    c = rotated_spec.voxel_centres()[2, 3, 1]
    pts = np.array([c, c + 0.01, rotated_spec.voxel_centres()[0, 0, 0]], np.float32)
    for b in ("numpy", "torch", "warp"):
        g = Voxelizer(rotated_spec, b, min_points=2)(pts)  # type: ignore[arg-type]
        assert g.sum() == 1 and g[2, 3, 1] == 1


@pytest.mark.parametrize("backend", ["torch", "warp"])
def test_depth_voxelizer_equals_unprojected_points(tiny_workcell: Workcell, backend: str) -> None:
    cam = tiny_workcell.cameras[0]
    w, h = cam.resolution
    rng = np.random.default_rng(2)
    depth = rng.uniform(0.3, 2.5, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.1] = 0.0
    depth[0, 0] = np.nan
    spec = VoxelGridSpec.from_workcell(tiny_workcell)
    ref = voxelize_numpy(depth_to_points(np.nan_to_num(depth, nan=0.0), cam), spec)
    dv = DepthVoxelizer(spec, cam, backend)  # type: ignore[arg-type]
    g = dv(depth)
    g = g.numpy() if hasattr(g, "numpy") else g
    np.testing.assert_array_equal(g, ref)
    assert dv.last_nonfinite == 1 and ref.sum() > 10


def test_depth_voxelizer_counts_non_finite_pixels_off_the_box(tiny_workcell: Workcell) -> None:
    """The warp kernel visits only the pixels whose ray crosses the box; the count covers them all."""
    cam = tiny_workcell.cameras[0]
    w, h = cam.resolution
    spec = VoxelGridSpec.from_workcell(tiny_workcell)
    dv = DepthVoxelizer(spec, cam, "warp")
    misses = np.nonzero(~(dv.z_out >= dv.z_in))[0]
    assert 0 < dv.n_rays < w * h and len(misses) > 3
    depth = np.full((h, w), 1.0, np.float32)
    flat = depth.reshape(-1)
    flat[misses[:2]] = np.nan
    flat[misses[2]] = np.inf
    flat[misses[3]] = -np.inf
    g = dv(depth)
    assert dv.last_nonfinite == 4
    ref = voxelize_numpy(depth_to_points(np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0), cam), spec)
    np.testing.assert_array_equal(g, ref)
    dv(np.ones((h, w), np.float32))
    assert dv.last_nonfinite == 0


@pytest.mark.parametrize("backend", ["torch", "warp"])
@pytest.mark.parametrize("stride", [2, 3])
def test_depth_voxelizer_stride_equals_the_decimated_image(
    tiny_workcell: Workcell, backend: str, stride: int
) -> None:
    """pixel_stride k: the grid of the image with every pixel off rows / columns 0, k, 2k ... zeroed."""
    cam = tiny_workcell.cameras[0]
    w, h = cam.resolution
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.3, 2.5, (h, w)).astype(np.float32)
    kept = np.zeros_like(depth)
    kept[::stride, ::stride] = depth[::stride, ::stride]
    spec = VoxelGridSpec.from_workcell(tiny_workcell)
    ref = voxelize_numpy(depth_to_points(kept, cam), spec)
    g = DepthVoxelizer(spec, cam, backend, pixel_stride=stride)(depth)  # type: ignore[arg-type]
    g = g.numpy() if hasattr(g, "numpy") else g
    np.testing.assert_array_equal(g, ref)
    assert ref.sum() > 5


def test_auto_pixel_stride_keeps_four_rays_per_voxel_at_the_far_corner(tiny_workcell: Workcell) -> None:
    from dataclasses import replace

    from toolaware_core.perception.voxelizer import auto_pixel_stride

    spec = VoxelGridSpec.from_workcell(tiny_workcell)
    cam = tiny_workcell.cameras[0]
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * (
        np.asarray(spec.size) / 2
    )
    T = spec.T_world_workspace
    d_max = np.linalg.norm(corners @ T[:3, :3].T + T[:3, 3] - np.asarray(cam.pose.xyz), axis=1).max()
    w, h = cam.resolution
    for c in (cam, replace(cam, resolution=(8 * w, 8 * h), intrinsics=None)):
        fx, fy, _, _ = c.focal_lengths()
        spacing = d_max / min(fx, fy)  # between neighbouring rays at the far corner
        k = auto_pixel_stride(spec, c)
        assert k == 1 or k * spacing <= spec.resolution / 4  # four rays per voxel width kept
        assert (k + 1) * spacing > spec.resolution / 4  # the largest such stride
    assert k > 1  # the 8x finer camera is decimated
    with pytest.raises(Exception, match="pixel_stride"):
        DepthVoxelizer(spec, cam, "torch", pixel_stride=0)


def test_depth_to_points_stride_unprojects_every_kth_pixel(tiny_workcell: Workcell) -> None:
    """``depth_to_points(depth, cam, k)``: the points of the pixels (k i, k j) only, in the same order and
    values as the full unprojection of an image with every other pixel blanked; a bad stride is refused."""
    from toolaware_core.errors import ToolawareError

    cam = tiny_workcell.cameras[0]
    w, h = cam.resolution
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.3, 2.5, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.2] = 0.0  # no return
    for k in (1, 2, 3):
        kept = np.zeros_like(depth)
        kept[::k, ::k] = depth[::k, ::k]
        np.testing.assert_array_equal(depth_to_points(depth, cam, k), depth_to_points(kept, cam))
    for bad in (0, 1.5):
        with pytest.raises(ToolawareError, match="pixel_stride"):
            depth_to_points(depth, cam, bad)  # type: ignore[arg-type]
