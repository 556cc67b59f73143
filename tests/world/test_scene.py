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
