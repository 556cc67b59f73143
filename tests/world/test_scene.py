"""Scene sampling keeps the workcell's ranges: tool regions and geometry, obstacles, targets, bouncing."""

from __future__ import annotations

from dataclasses import replace

import torch

from toolaware_core.workcell import Workcell
from toolaware_core.world import BatchedWorld
from toolaware_core.world.costs import capsule_clearance, scene_sdf
from toolaware_core.world.scene import sample_tools

from .conftest import SMALL


def test_tool_boxes_and_geometry_stay_in_range(workcell: Workcell) -> None:
    g = torch.Generator().manual_seed(0)
    t = sample_tools(workcell, 500, g, torch.device("cpu"))
    tr = workcell.tool
    assert bool((t.size >= torch.tensor(tr.size_min)).all() & (t.size <= torch.tensor(tr.size_max)).all())
    base_offset = t.offset - torch.stack([torch.zeros(500), torch.zeros(500), t.size[:, 2] / 2], -1)
    assert bool((base_offset >= torch.tensor(tr.offset_min) - 1e-7).all())
    assert bool((base_offset <= torch.tensor(tr.offset_max) + 1e-7).all())
    lo, hi = t.offset - t.size / 2 - 1e-6, t.offset + t.size / 2 + 1e-6
    parts_lo, parts_hi = t.part_centre - t.part_half, t.part_centre + t.part_half
    assert bool((parts_lo >= lo[:, None]).all() & (parts_hi <= hi[:, None]).all())
    r = t.cable_radius[..., None]
    for p in (t.cable_p0, t.cable_p1):
        assert bool(((p - r) >= lo[:, None]).all() & ((p + r) <= hi[:, None]).all())
    assert 0.3 < float(t.part_active[:, 3].float().mean()) < 0.7  # the camera body is optional
    assert 0.3 < float(t.cable_active[:, 0].float().mean()) < 0.7


def test_reset_places_obstacles_clear_of_start_and_target(workcell: Workcell) -> None:
    w = BatchedWorld(workcell, 64, seed=2, config=SMALL)
    ws = workcell.workspace
    on = w.obst_on
    counts = on.sum(-1)
    assert int(counts.max()) <= workcell.obstacles.count_max and bool(on.any())
    bottom = ws.pose.xyz[2] - ws.size[2] / 2
    z0 = w.obst[..., 7] - w.obst[..., 8]
    assert bool(((z0 - bottom).abs() < 1e-5)[on].all())  # standing on the floor
    h = 2 * w.obst[..., 8][on]
    assert bool(
        (h >= workcell.obstacles.height_min - 1e-6).all() & (h <= workcell.obstacles.height_max + 1e-6).all()
    )
    dx = (w.obst[..., 0] - ws.pose.xyz[0]).abs()[on]
    dy = (w.obst[..., 1] - ws.pose.xyz[1]).abs()[on]
    assert bool((dx <= ws.size[0] / 2 + 1e-6).all() & (dy <= ws.size[1] / 2 + 1e-6).all())
    p_t = (w.T_world_base @ w.T_base_target)[:, None, :3, 3]
    d_t = scene_sdf(p_t, w.obst, on, w.fixtures[:0])[:, 0]
    assert bool((d_t > workcell.targets.min_clearance_m).all())
    a, b, _ = w._capsules(w.q)
    d_r = capsule_clearance(a, b, w.cap_r, w.obst, on, w.fixtures[:0], w.fixture_mask[:, :0])
    assert bool((d_r > w.cfg.obstacle_robot_clearance_m - 1e-3).all())
    speed = w.obst_vel.norm(dim=-1)[on]
    assert bool((speed <= workcell.obstacles.speed_max + 1e-6).all()) and bool((speed > 0).any())


def test_targets_are_reachable_and_in_range(tiny_world: BatchedWorld) -> None:
    w = tiny_world
    p = w.pool_T[:, :3, 3]
    ts = w.workcell.targets
    assert bool(
        (p >= torch.tensor(ts.position_min) - 1e-5).all() & (p <= torch.tensor(ts.position_max) + 1e-5).all()
    )
    assert bool((w.pool >= w.q_lower).all() & (w.pool <= w.q_upper).all())
    # the target pose is the FK of a pool configuration: reachable by construction
    T = w.kin.frame_transforms(w.pool)[:, 0]
    torch.testing.assert_close(T, w.pool_T)


def test_moving_obstacles_bounce_inside_the_footprint(tiny_workcell: Workcell) -> None:
    w = BatchedWorld(tiny_workcell, 4, seed=0, config=replace(SMALL, terminate_on_collision=False))
    ws = w.workcell.workspace
    w.obst_vel = torch.full_like(w.obst_vel, 0.5)
    speed0 = w.obst_vel.norm(dim=-1)
    for _ in range(150):
        w.step(w.q.clone())
        w.steps[:] = 0  # keep the episode running
    dx = (w.obst[..., 0] - ws.pose.xyz[0]).abs()
    dy = (w.obst[..., 1] - ws.pose.xyz[1]).abs()
    assert bool((dx <= ws.size[0] / 2 + 1e-5).all() & (dy <= ws.size[1] / 2 + 1e-5).all())
    torch.testing.assert_close(w.obst_vel.norm(dim=-1), speed0)


def test_path_blockers_stand_on_the_straight_ee_path(workcell: Workcell) -> None:
    """block_path_fraction = 1: every obstacle is static, centred on the middle 40 % of the straight
    start-to-target segment (within 3 cm), reaching 5 cm above it there, and still clear of the start
    and the target; the straight path runs into it (checked by sampling the segment)."""
    w = BatchedWorld(workcell, 64, seed=3, config=replace(SMALL, block_path_fraction=1.0))
    on = w.obst_on
    assert int(on.sum()) >= 8  # enough blockers found a valid place to test
    assert bool((w.obst_vel.norm(dim=-1)[on] == 0).all())
    p0 = w._capsules(w.q)[2][:, :3, 3]  # start EE, world
    p1 = (w.T_world_base @ w.T_base_target)[:, :3, 3]
    c = w.obst[..., :2]
    seg = (p1 - p0)[:, None, :2]
    s = (((c - p0[:, None, :2]) * seg).sum(-1) / (seg * seg).sum(-1)).clamp(0, 1)  # projection
    foot = p0[:, None, :2] + s[..., None] * seg
    dist = (c - foot).norm(dim=-1)
    assert bool((dist[on] <= 0.03 * 2**0.5 + 1e-4).all())
    assert bool(((s[on] >= 0.3 - 0.1) & (s[on] <= 0.7 + 0.1)).all())
    # tall enough: the top is 5 cm above the path at the projection (or at the height cap)
    z_path = p0[:, None, 2] + s * (p1 - p0)[:, None, 2]
    top = w.obst[..., 7] + w.obst[..., 8]
    cap = workcell.workspace.pose.xyz[2] - workcell.workspace.size[2] / 2 + workcell.obstacles.height_max
    # the xy jitter moves the projection along the path by up to 4.3 cm: allow the path's rise over it
    ds = 0.0425 / seg.norm(dim=-1)
    slack = (p1 - p0)[:, None, 2].abs() * ds
    need = torch.minimum(z_path + 0.05 - slack, torch.full_like(z_path, cap - 1e-5))
    assert bool((top[on] >= need[on]).all())
    # the straight path meets the obstacle: some sample on the segment is inside it
    t = torch.linspace(0, 1, 201)
    pts = p0[:, None] + t[None, :, None] * (p1 - p0)[:, None]  # (N, 201, 3)
    d = scene_sdf(pts, w.obst, on, w.fixtures[:0])  # (N, 201)
    has = on.any(-1)
    hit = (d < 0).any(-1)
    assert float(hit[has].float().mean()) > 0.9
    # still clear of the start and the target, like every obstacle
    d_t = scene_sdf(p1[:, None], w.obst, on, w.fixtures[:0])[:, 0]
    assert bool((d_t > workcell.targets.min_clearance_m).all())


def test_block_path_fraction_out_of_range_is_refused() -> None:
    import pytest

    from toolaware_core.world import WorldConfig, WorldConfigError, training_world_config

    with pytest.raises(WorldConfigError, match=r"block_path_fraction.*\[0, 1\]"):
        WorldConfig(block_path_fraction=1.5)
    assert WorldConfig().block_path_fraction == 0.0  # the evaluation world: random scenes
    assert training_world_config(labels=False).block_path_fraction > 0


def test_sweeping_targets_move_at_their_speed_to_the_final_target(workcell: Workcell) -> None:
    """sweep_fraction = 1: the target starts at the start EE position, moves in a straight line at the
    drawn speed (hand-computed position after k ticks) and stops at the final target."""
    cfg = replace(SMALL, sweep_fraction=1.0, terminate_on_collision=False, labels=False)
    w = BatchedWorld(workcell, 8, seed=4, config=cfg)
    p_ee0 = w._capsules(w.q)[2]  # world
    p_start = (torch.linalg.inv(w.T_world_base) @ p_ee0)[:, :3, 3]
    torch.testing.assert_close(w.T_base_target[:, :3, 3], p_start, atol=1e-5, rtol=0)
    lo, hi = cfg.sweep_speed_mps
    assert bool(((w.sweep_v >= lo) & (w.sweep_v <= hi)).all())
    R0 = w.T_base_target[:, :3, :3].clone()
    p0, p1, v = w.sweep_p0.clone(), w.sweep_p1.clone(), w.sweep_v.clone()
    L = (p1 - p0).norm(dim=-1)
    for k in range(1, 26):
        w.step(w.q.clone())
        expect = p0 + ((v * k * w.dt / L).clamp(max=1.0))[:, None] * (p1 - p0)
        torch.testing.assert_close(w.T_base_target[:, :3, 3], expect, atol=1e-5, rtol=0)
        torch.testing.assert_close(w.T_base_target[:, :3, :3], R0)  # orientation: the final one
    far = int(torch.ceil((L / v).max() / w.dt)) + 1
    for _ in range(far - 25):
        w.step(w.q.clone())
    torch.testing.assert_close(w.T_base_target[:, :3, 3], p1, atol=1e-5, rtol=0)


def test_targets_stay_put_without_sweeps(tiny_world: BatchedWorld) -> None:
    T0 = tiny_world.T_base_target.clone()
    for _ in range(5):
        obs = tiny_world.step(tiny_world.q.clone()).obs
        assert bool((obs.target_velocity == 0).all())
    assert bool((tiny_world.sweep_v == 0).all())
    torch.testing.assert_close(tiny_world.T_base_target, T0)


def test_the_observed_target_velocity_is_the_sweeps(workcell: Workcell) -> None:
    """``WorldObs.target_velocity``: 0 on the first tick, then the sweep's speed along its line
    (hand-computed), 0 again once the target has arrived, and 0 on a new episode's first tick."""
    cfg = replace(SMALL, sweep_fraction=1.0, terminate_on_collision=False, labels=False)
    w = BatchedWorld(workcell, 8, seed=4, config=cfg)
    obs = w.reset(seed=4)
    assert bool((obs.target_velocity == 0).all())
    p0, p1, v = w.sweep_p0.clone(), w.sweep_p1.clone(), w.sweep_v.clone()
    L = (p1 - p0).norm(dim=-1)
    moving = v * 3 * w.dt < L  # still on the line after 3 ticks (all of them: sweeps are 0.1 m or more)
    assert bool(moving.all())
    for _ in range(3):
        obs = w.step(w.q.clone()).obs
    expect = (v / L)[:, None] * (p1 - p0)
    torch.testing.assert_close(obs.target_velocity, expect, atol=2e-4, rtol=0)
    far = int(torch.ceil((L / v).max() / w.dt)) + 2
    for _ in range(far):
        obs = w.step(w.q.clone()).obs
    assert bool((obs.target_velocity.abs() < 1e-4).all())  # arrived: the target stays
    w.time_limit.fill_(int(w.steps.max()) + 1)  # every episode ends at the next step
    obs = w.step(w.q.clone()).obs
    assert bool((obs.target_velocity == 0).all())
