"""Simulated depth camera: analytic reference, backend agreement, noise statistics."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from toolaware_core.geometry.transforms import make_transform
from toolaware_core.sim.camera import SimDepthCamera, apply_noise
from toolaware_core.sim.obstacles import ScriptedObstacle
from toolaware_core.sim.synthetic import synthetic_frame
from toolaware_core.sim.world import SimWorld
from toolaware_core.workcell import Workcell


@pytest.fixture(scope="module")
def world(tiny_workcell: Workcell) -> SimWorld:
    ob = ScriptedObstacle("box", (0.12, 0.1, 0.3), (0.5, 0.1, 0.15))
    return SimWorld(tiny_workcell, (ob,), camera_noise=False)


def test_mujoco_depth_equals_analytic_boxes(world: SimWorld, tiny_workcell: Workcell) -> None:
    cam = world.camera
    n = len(cam.rays_world)
    geomid, dist = np.zeros(n, np.int32), np.zeros(n)
    mujoco.mj_multiRay(
        world.model,
        world.data,
        cam.T_world_camera[:3, 3],
        cam.rays_world.ravel(),
        None,
        1,
        -1,
        geomid,
        dist,
        None,
        n,
        10.0,
    )
    depth = cam.depth(world.data, noise=False).reshape(-1)
    box = [(make_transform((0.5, 0.1, 0.15), (0, 0, 0)), np.array([0.12, 0.1, 0.3]))]
    ref = synthetic_frame(tiny_workcell, box, noise=False)[0].reshape(-1)
    env = set(world.env_geoms)
    sel = np.array([g in env for g in geomid]) & (depth > 0)
    assert sel.sum() > 100  # table and obstacle fill much of the image
    np.testing.assert_allclose(depth[sel], ref[sel], atol=1e-5)


def test_warp_and_mujoco_backends_agree(world: SimWorld) -> None:
    cm = world.camera
    cw = SimDepthCamera(world.model, cm.cam, "warp")
    n = len(cm.rays_world)
    geomid, dist = np.zeros(n, np.int32), np.zeros(n)
    mujoco.mj_multiRay(
        world.model,
        world.data,
        cm.T_world_camera[:3, 3],
        cm.rays_world.ravel(),
        None,
        1,
        -1,
        geomid,
        dist,
        None,
        n,
        10.0,
    )
    dm, dw = cm.depth(world.data, noise=False).ravel(), cw.depth(world.data, noise=False).ravel()
    both = (dm > 0) & (dw > 0)
    assert both.mean() > 0.3
    is_box = np.array([g >= 0 and world.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX for g in geomid])
    # boxes are exact in both; capsules are tessellated (16 segments) for warp: chord error < 2 mm
    np.testing.assert_allclose(dw[both & is_box], dm[both & is_box], atol=1e-4)
    curved = both & ~is_box
    # silhouette pixels (a large share of a 64 x 48 image) may hit what lies behind
    assert np.mean(np.abs(dw - dm)[curved] < 3e-3) > 0.9
    assert np.mean((dm > 0) != (dw > 0)) < 0.02


def test_points_unproject_to_depth(world: SimWorld) -> None:
    depth, pts, _ = world.render()
    cam = world.camera
    z = (pts - cam.T_world_camera[:3, 3]) @ cam.T_world_camera[:3, 2]
    np.testing.assert_allclose(np.sort(z), np.sort(depth[depth > 0]), atol=1e-5)


def test_noise_model_statistics(tiny_workcell: Workcell) -> None:
    cam = dataclasses.replace(
        tiny_workcell.cameras[0], noise_base_m=0.002, noise_quadratic=0.01, dropout=0.1, speckle=0.05
    )
    z = np.full(200_000, 2.0)
    out = apply_noise(z, cam, np.random.default_rng(0)).astype(float)
    assert np.mean(out == 0) == pytest.approx(0.1, abs=0.005)  # dropout
    near = out[np.abs(out - 2.0) < 0.2]
    sigma = 0.002 + 0.01 * 4.0
    assert near.std() == pytest.approx(sigma, rel=0.05)
    far = (out > 0) & (np.abs(out - 2.0) > 6 * sigma)  # speckle away from the surface
    lo, hi = cam.range_m
    frac_far = 0.05 * (1 - 12 * sigma / (hi - lo))  # uniform speckle outside the +-6 sigma band
    assert np.mean(far) == pytest.approx(frac_far, abs=0.004)
    assert out.max() <= hi and out[out > 0].min() >= lo
