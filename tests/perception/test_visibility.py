"""Seen voxel centres from a depth image and from a cloud, against a wall whose answer is known, and the
batched world's observation grid."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.perception.visibility import DepthVisibility, PointsVisibility, observation_grid
from toolaware_core.perception.voxelizer import UNSEEN, VoxelGridSpec, depth_to_points
from toolaware_core.workcell import Workcell


def _optical(spec: VoxelGridSpec, cam) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # noqa: ANN001
    """Per voxel centre, by a loop: optical depth z and pixel (u, v) of the pinhole camera."""
    T = make_transform(cam.pose.xyz, cam.pose.rpy)
    fx, fy, cx, cy = cam.focal_lengths()
    zs, us, vs = [], [], []
    for c in spec.voxel_centres().reshape(-1, 3):
        p = T[:3, :3].T @ (c - T[:3, 3])
        zs.append(p[2])
        us.append(fx * p[0] / p[2] + cx)
        vs.append(fy * p[1] / p[2] + cy)
    return np.array(zs), np.array(us), np.array(vs)


def _wall_case(wc: Workcell) -> tuple[VoxelGridSpec, object, float, np.ndarray, np.ndarray]:
    """A wall across the whole image at the median optical depth of the centres: those clearly in front of
    it (in view) are seen, those clearly behind and those out of view are not."""
    spec = VoxelGridSpec.from_workcell(wc)
    cam = wc.cameras[0]
    z, u, v = _optical(spec, cam)
    w, h = cam.resolution
    in_view = (
        (u >= 0.5)
        & (u < w - 1.5)
        & (v >= 0.5)
        & (v < h - 1.5)
        & (z >= cam.range_m[0])
        & (z <= cam.range_m[1])
    )
    wall = float(np.median(z[in_view]))
    margin = spec.resolution  # a cell either side of the wall: the exact half-cell rule lies between
    seen = in_view & (z < wall - margin)
    hidden = (z > wall + margin) | ~in_view & ((u < -1) | (u > w + 1) | (v < -1) | (v > h + 1))
    return spec, cam, wall, seen.reshape(spec.shape), hidden.reshape(spec.shape)


def test_depth_visibility_of_a_wall(workcell: Workcell) -> None:
    spec, cam, wall, want_seen, want_hidden = _wall_case(workcell)
    assert want_seen.sum() > 50 and want_hidden.sum() > 50
    w, h = cam.resolution
    dv = DepthVisibility(spec, cam)
    got = dv(np.full((h, w), wall, np.float32))
    assert got.dtype == bool and got.shape == spec.shape
    assert got[want_seen].all() and not got[want_hidden].any()
    # a pixel without a return sees nothing; the torch path is the numpy one
    assert not dv(np.zeros((h, w), np.float32)).any()
    noisy = np.full((h, w), wall, np.float32)
    noisy[::7, ::5] = 0.0
    noisy[3::11, :] = np.nan
    got_np = dv(noisy)
    got_t = dv(torch.from_numpy(noisy))
    assert isinstance(got_t, torch.Tensor) and torch.equal(got_t, torch.from_numpy(got_np))
    assert got_np.sum() < got.sum()
    with pytest.raises(ToolawareError, match="depth shape"):
        dv(np.zeros((h + 1, w), np.float32))


def test_points_visibility_of_a_wall(workcell: Workcell) -> None:
    spec, cam, wall, want_seen, want_hidden = _wall_case(workcell)
    w, h = cam.resolution
    depth = np.full((h, w), wall, np.float32)
    pts = depth_to_points(depth, cam)[::3]  # a decimated cloud: a 4 x 4 z-buffer pixel still fills
    pv = PointsVisibility(spec, [cam], pixel_block=4)
    got = pv(pts)
    assert got[want_seen].all() and not got[want_hidden].any()
    # the depth image's answer on the cells away from the wall and the image border
    ref = DepthVisibility(spec, cam)(depth)
    assert np.array_equal(got[want_seen | want_hidden], ref[want_seen | want_hidden])
    assert not pv(np.zeros((0, 3))).any()
    assert not pv(np.full((5, 3), np.nan)).any()
    # a second camera adds what it sees
    other = dataclasses.replace(cam, name="other", pose=dataclasses.replace(cam.pose, xyz=(0.5, 1.05, 0.65)))
    both = PointsVisibility(spec, [cam, other], pixel_block=4)(pts)
    assert (both >= got).all()


def test_observation_grid_marks_the_unseen_cells() -> None:
    occ = np.array([1.0, 0.0, 0.0, 1.0], np.float32)
    seen = np.array([True, True, False, False])
    np.testing.assert_array_equal(observation_grid(occ, seen), [1.0, 0.0, UNSEEN, 1.0])
    got = observation_grid(torch.from_numpy(occ), torch.from_numpy(seen))
    torch.testing.assert_close(got, torch.tensor([1.0, 0.0, UNSEEN, 1.0]))


def test_world_observation_grid(tiny_workcell: Workcell) -> None:
    """The batched world's voxels: 1 where a return fell, UNSEEN where no camera saw the centre."""
    from toolaware_core.world import BatchedWorld

    w = BatchedWorld(tiny_workcell, 3, "cpu", seed=5)
    obs = w.reset()
    for _ in range(3):
        out = w.step(w.nominal_action())
    obs, lab = out.obs, out.labels
    v = obs.voxels
    assert set(torch.unique(v).tolist()) <= {UNSEEN, 0.0, 1.0}
    assert (v == UNSEEN).any() and (v == 0).any() and (v == 1).any()
    torch.testing.assert_close((v == UNSEEN), ~lab.visible & (v < 0.5))


def test_visibility_model_warm_start_keeps_the_source(tiny_workcell: Workcell) -> None:
    """The head's new "seen" input starts at zero: the warm-started model is the source on any observation
    grid, and the source itself reads only the occupancy (UNSEEN = 0)."""
    from toolaware_core.perception.config import PerceptionConfig
    from toolaware_core.perception.model import PerceptionModel
    from toolaware_core.perception.train import warm_start
    from toolaware_core.world import BatchedWorld

    torch.manual_seed(0)
    src = PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(visibility_input=False)).eval()
    m = PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(visibility_input=True)).eval()
    assert m.cell1.weight.shape[1] == src.cell1.weight.shape[1] + 1
    warm_start(m, src)
    obs = BatchedWorld(tiny_workcell, 2, "cpu", seed=1).reset()
    prev = torch.rand(obs.voxels.shape)
    with torch.no_grad():
        a = src(obs.voxels, prev, obs.proprio)
        b = m(obs.voxels, prev, obs.proprio)
        c = src(obs.voxels.clamp_min(0), prev, obs.proprio)
        torch.testing.assert_close(b.occ_logits, a.occ_logits)
        torch.testing.assert_close(c.occ_logits, a.occ_logits)
        m.cell1.weight[:, -1] = 1.0
        d = m(obs.voxels, prev, obs.proprio)
    assert (d.occ_logits - a.occ_logits).abs().max() > 1e-3
    torch.testing.assert_close(d.latent, a.latent)  # the encoder does not read "seen"
