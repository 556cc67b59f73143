"""The critic's near-point features (``PerceptionConfig.critic_near_points``): the body's and the tool box's
distance to the cloud's obstacle returns next to the robot, at the current and the path poses."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from toolaware_core.geometry.transforms import make_transform
from toolaware_core.perception.batch1 import Batch1Graph
from toolaware_core.perception.config import PerceptionConfig, PerceptionConfigError
from toolaware_core.perception.data import NominalRollouts
from toolaware_core.perception.model import FrozenPerception, PerceptionModel
from toolaware_core.perception.self_geometry import FAR_M
from toolaware_core.perception.train import default_world_factory, warm_start
from toolaware_core.world import BatchedWorld, WorldConfig

from .test_batch1 import _proprio, _randomize, load_chain_cached


def _brute(chain, wc, proprio: torch.Tensor, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """Distances of world points (P, 3) to the capsules (signed, minus the radius) and to the tool box
    (signed box distance), point by point in numpy, at proprio (P_dim,)."""
    nq = chain.nq
    q = proprio[:nq].double().numpy()
    T_wb = make_transform(wc.robot.base.xyz, wc.robot.base.rpy)
    pb = (points_world - T_wb[:3, 3]) @ T_wb[:3, :3]  # base frame
    seg = chain.capsule_segments(q)
    r = np.array([c.radius for c in chain.capsules])
    body = np.full(len(pb), np.inf)
    for (a, b), rad in zip(seg, r, strict=True):
        ab = b - a
        t = np.clip(((pb - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
        body = np.minimum(body, np.linalg.norm(pb - (a + t[:, None] * ab), axis=1) - rad)
    i = 3 * nq + 18
    size, off = proprio[i : i + 3].double().numpy(), proprio[i + 3 : i + 6].double().numpy()
    T = chain.link_pose(q, chain.ee_frame)
    local = (pb - T[:3, 3]) @ T[:3, :3] - off
    qd = np.abs(local) - size / 2
    tool = np.linalg.norm(np.maximum(qd, 0.0), axis=1) + np.minimum(qd.max(1), 0.0)
    return body, tool


def test_point_distances_match_a_loop_over_points(workcell) -> None:  # noqa: ANN001
    m = PerceptionModel.from_workcell(workcell).eval()
    sd = m.self_distance
    chain = load_chain_cached(m)
    rng = np.random.default_rng(1)
    pr = torch.cat([_proprio(chain, rng) for _ in range(3)])
    pts = rng.uniform([-0.2, -0.8, 0.0], [1.0, 0.8, 1.0], (3, 40, 3))
    pts[1, 5:] = np.inf  # env 1: five points, the rest none
    with torch.no_grad():
        db, dt = sd.point_parts(pr, torch.as_tensor(pts, dtype=torch.float32))
    for i in range(3):
        ok = np.isfinite(pts[i]).all(1)
        wb, wt = _brute(chain, workcell, pr[i], pts[i][ok])
        np.testing.assert_allclose(db[i].numpy()[ok], wb, atol=2e-5)
        np.testing.assert_allclose(dt[i].numpy()[ok], wt, atol=2e-5)
        assert np.all(db[i].numpy()[~ok] > FAR_M) and np.all(dt[i].numpy()[~ok] > FAR_M)


@pytest.mark.parametrize("path", [False, True], ids=["current_pose", "with_path"])
def test_near_point_features_are_the_nearest_point_at_each_pose(workcell, path: bool) -> None:  # noqa: ANN001
    cfg = PerceptionConfig(critic_near_points=True, critic_path=path, path_steps=3)
    m = PerceptionModel.from_workcell(workcell, cfg).eval()
    chain = load_chain_cached(m)
    rng = np.random.default_rng(2)
    n, clip = 3, cfg.path_clip_m
    pr = torch.cat([_proprio(chain, rng) for _ in range(n)])
    T_wb = make_transform(workcell.robot.base.xyz, workcell.robot.base.rpy)
    pts = np.full((n, 16, 3), np.inf)
    for i in range(n):  # points around the flange (some within the clip, some inside the arm)
        flange = T_wb @ chain.link_pose(pr[i, : chain.nq].double().numpy(), chain.ee_frame)
        pts[i, :12] = flange[:3, 3] + rng.normal(0, 0.15, (12, 3))
    pts[2] = np.inf  # no point at all: every feature clips to 1
    path_q = m.path_poses(pr) if path else None
    with torch.no_grad():
        got = m.near_point_features(pr, torch.as_tensor(pts, dtype=torch.float32), path_q).numpy()
    k = 1 + (3 if path else 0)
    assert got.shape == (n, 2 * k)
    for i in range(n):
        for j in range(k):
            p1 = pr[i].clone()
            if j > 0:
                p1[: chain.nq] = path_q[i, j - 1]
            ok = np.isfinite(pts[i]).all(1)
            if not ok.any():
                assert np.all(got[i] == 1.0)
                continue
            wb, wt = _brute(chain, workcell, p1, pts[i][ok])
            np.testing.assert_allclose(got[i, j], np.clip(wb.min(), 0, clip) / clip, atol=1e-5)
            np.testing.assert_allclose(got[i, k + j], np.clip(wt.min(), 0, clip) / clip, atol=1e-5)
    assert got[:2].min() < 1.0
    none = m.near_point_features(pr, None, path_q)
    assert torch.all(none == 1.0) and none.shape == (n, 2 * k)


def test_a_near_point_model_warm_started_from_one_without_computes_the_same_values(tiny_workcell) -> None:  # noqa: ANN001
    src = _randomize(PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(critic_path=True)), 4)
    m = PerceptionModel.from_workcell(
        tiny_workcell, dataclasses.replace(src.config, critic_near_points=True)
    ).eval()
    warm_start(m, src)
    world = default_world_factory(tiny_workcell, 4, "cpu", 3, near_points=True)
    obs = world.reset()
    for _ in range(4):
        obs = world.step(world.nominal_action()).obs
    mem = torch.zeros_like(obs.voxels)
    with torch.no_grad():
        a = src(obs.voxels, mem, obs.proprio)
        b = m(obs.voxels, mem, obs.proprio, None, None, obs.near_points)
    torch.testing.assert_close(b.v_body, a.v_body)
    torch.testing.assert_close(b.v_tool, a.v_tool)
    assert b.critic_input.shape[1] == a.critic_input.shape[1] + 2 * (1 + src.config.path_steps)


@pytest.mark.parametrize("path_steps", [0, 1, 2], ids=["current_pose", "one_path_pose", "two_path_poses"])
def test_the_frozen_model_takes_the_near_points(workcell, path_steps: int) -> None:  # noqa: ANN001
    """The batch-1 graph (warp kinematics) and the traced forward (torch kinematics) equal the eager
    model; a call's points are padded with rows of inf (fewer) or cut (more) to the frozen count, and
    none reads 1."""
    path = path_steps > 0
    cfg = PerceptionConfig(
        critic_near_points=True, critic_path=path, path_target_motion=path, path_steps=max(path_steps, 1)
    )
    m = _randomize(PerceptionModel.from_workcell(workcell, cfg), 6)
    n_near = 2 * (1 + path_steps)
    with torch.no_grad():
        m.critic[0].weight[:, -n_near:].normal_(0, 2.0)  # the near-point inputs count
    fast, slow = FrozenPerception(m), FrozenPerception(m, warp_kinematics=False)
    assert (fast.graph, fast.kinematics) == ("batch1", "warp") and fast.near
    assert slow.graph == "traced_forward" and slow.near
    b1 = Batch1Graph(m).eval()
    chain = load_chain_cached(m)
    rng = np.random.default_rng(5)
    T_wb = make_transform(workcell.robot.base.xyz, workcell.robot.base.rpy)
    for count in (10, FrozenPerception.NEAR_POINTS, 80):
        vox = torch.as_tensor(rng.random((1, *m.grid_shape)) < 0.1, dtype=torch.float32)
        prev = torch.as_tensor(rng.random((1, *m.grid_shape)), dtype=torch.float32)
        pr = _proprio(chain, rng)
        flange = T_wb @ chain.link_pose(pr[0, : chain.nq].double().numpy(), chain.ee_frame)
        pts = torch.as_tensor(flange[:3, 3] + rng.normal(0, 0.1, (1, count, 3)), dtype=torch.float32)
        tv = torch.as_tensor(rng.normal(0, 0.2, (1, 3)), dtype=torch.float32)
        keep = pts[:, : FrozenPerception.NEAR_POINTS]
        pts[0, 1] = float("inf")  # a missing point among them
        with torch.no_grad():
            ref = m(vox, prev, pr, None, tv, keep)
            none_ref = m(vox, prev, pr, None, tv, None)
            _, _, gb, gt = b1(vox, prev, pr, None, None, tv, keep)
            torch.testing.assert_close(gb, ref.v_body_logit, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(gt, ref.v_tool_logit, atol=1e-5, rtol=1e-5)
            for f in (fast, slow):
                got = f(vox, prev, pr, None, tv, pts)
                none = f(vox, prev, pr, None, tv)
                torch.testing.assert_close(got.v_body_logit, ref.v_body_logit, atol=1e-5, rtol=1e-5)
                torch.testing.assert_close(got.v_tool_logit, ref.v_tool_logit, atol=1e-5, rtol=1e-5)
                torch.testing.assert_close(none.v_body_logit, none_ref.v_body_logit, atol=1e-5, rtol=1e-5)
        assert float((ref.v_body_logit - none_ref.v_body_logit).abs()) > 1e-4


def test_rollouts_keep_the_near_points_and_refuse_a_world_without(tiny_workcell) -> None:  # noqa: ANN001
    m = PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(critic_near_points=True)).eval()
    world = default_world_factory(tiny_workcell, 4, "cpu", 8, near_points=True)
    rollouts = NominalRollouts(world)
    first = rollouts.obs.near_points.clone()
    batch = rollouts.collect(m, 3, critic_inputs=True)
    assert batch.near_points is not None and batch.near_points.shape == (4, 4, *first.shape[1:])
    torch.testing.assert_close(batch.near_points[0], first)
    torch.testing.assert_close(batch.near_points[3], rollouts.obs.near_points)
    plain = BatchedWorld(tiny_workcell, 4, "cpu", seed=8, config=WorldConfig(target_pool=16))
    with pytest.raises(Exception, match="near points"):
        NominalRollouts(plain).collect(m, 2)


def test_near_point_config_needs_the_measured_features() -> None:
    with pytest.raises(PerceptionConfigError, match="critic_near_points"):
        PerceptionConfig(critic_near_points=True, critic_measured=False)
    assert not PerceptionConfig().critic_near_points


def _memory_model(wc):  # noqa: ANN001, ANN202
    cfg = PerceptionConfig(
        critic_near_points=True, near_points_memory=True, near_memory_count=4, near_memory_ticks=3
    )
    return PerceptionModel.from_workcell(wc, cfg).eval()


def test_the_near_point_memory_keeps_hidden_points_off_the_arm(workcell) -> None:  # noqa: ANN001
    """A remembered point stays while its voxel is unseen, it is off the arm and young; a seen voxel, the
    arm moving into it or its age drops it; the nearest ``count`` to the arm are kept; reset forgets."""
    from toolaware_core.perception.near_memory import NearPointMemory

    m = _memory_model(workcell)
    chain = load_chain_cached(m)
    mem = NearPointMemory.for_model(m, 1)
    assert mem is not None and NearPointMemory.for_model(PerceptionModel.from_workcell(workcell), 1) is None
    rng = np.random.default_rng(7)
    pr = _proprio(chain, rng)
    T_wb = make_transform(workcell.robot.base.xyz, workcell.robot.base.rpy)
    flange = (T_wb @ chain.link_pose(pr[0, : chain.nq].double().numpy(), chain.ee_frame))[:3, 3]
    from toolaware_core.perception.self_geometry import voxel_centres_world

    with torch.no_grad():
        d = torch.minimum(*m.self_distance.parts(pr))[0].numpy()
    centres = voxel_centres_world(workcell).reshape(-1, 3)
    i = int(np.argmin(np.abs(d - 0.12)))  # a voxel centre 12 cm off the arm
    far = torch.as_tensor(centres[i], dtype=torch.float32)[None, None]  # (1, 1, 3)
    none = torch.full((1, 1, 3), float("inf"))
    M = math.prod(m.grid_shape)
    unseen = torch.zeros(1, M, dtype=torch.bool)
    got = mem.update(far, unseen, pr)
    torch.testing.assert_close(got[0, 0], far[0, 0])
    assert not torch.isfinite(got[0, 1:]).any()
    got = mem.update(none, unseen, pr)  # hidden: kept
    torch.testing.assert_close(got[0, 0], far[0, 0])
    # its voxel seen now: dropped
    seen = unseen.clone()
    seen[0, i] = True
    assert not torch.isfinite(mem.update(none, seen, pr)).any()
    mem.update(far, unseen, pr)
    for _ in range(3):  # ages 1, 2, then 3 = max_age: dropped
        got = mem.update(none, unseen, pr)
    assert not torch.isfinite(got).any()
    # a remembered point the arm has moved into is dropped; fresh points are always kept
    on_arm = torch.as_tensor(flange, dtype=torch.float32)[None, None]
    got = mem.update(on_arm, unseen, pr)
    torch.testing.assert_close(got[0, 0], on_arm[0, 0])
    assert not torch.isfinite(mem.update(none, unseen, pr)).any()
    # the nearest count (4) of six, the nearest first
    pts = torch.as_tensor(
        flange + np.array([[0.0, 0.0, 0.1 + 0.03 * i] for i in range(6)]), dtype=torch.float32
    )[None]
    got = mem.update(pts.flip(1), unseen, pr)
    torch.testing.assert_close(got[0], pts[0, :4])
    mem.reset(torch.tensor([True]))
    assert not torch.isfinite(mem.points).any()


def test_the_rollouts_keep_a_near_point_memory(tiny_workcell) -> None:  # noqa: ANN001
    m = PerceptionModel.from_workcell(
        tiny_workcell,
        PerceptionConfig(critic_near_points=True, near_points_memory=True, near_memory_count=16),
    ).eval()
    world = default_world_factory(tiny_workcell, 4, "cpu", 9, near_points=True)
    rollouts = NominalRollouts(world)
    batch = rollouts.collect(m, 3)
    assert rollouts.near_memory is not None and batch.near_points is not None
    assert batch.near_points.shape[2] == m.config.near_memory_count
    with pytest.raises(PerceptionConfigError, match="near_points_memory"):
        PerceptionConfig(near_points_memory=True)
