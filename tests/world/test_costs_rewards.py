"""Costs and rewards against hand-computed values, and the world's collision costs on placed obstacles."""

from __future__ import annotations

import math

import torch

from toolaware_core.world import BatchedWorld
from toolaware_core.world import costs as C
from toolaware_core.world.rewards import compute_rewards
from toolaware_core.world.scene import pack_prism


def _prism(cols: list[torch.Tensor]) -> torch.Tensor:
    """Packed prisms (N, 1, 9) from 8 columns (N, 1): cx, cy, yaw, hx, hy, rr, zc, hz."""
    return pack_prism(cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], cols[6], cols[7])


def _T(x: float, y: float, z: float, yaw: float = 0.0) -> torch.Tensor:
    T = torch.eye(4)
    T[0, 0] = T[1, 1] = math.cos(yaw)
    T[0, 1], T[1, 0] = -math.sin(yaw), math.sin(yaw)
    T[:3, 3] = torch.tensor([x, y, z])
    return T


def test_rewards_hand_computed() -> None:
    T_ee = torch.stack([torch.eye(4), torch.eye(4)])
    T_t = torch.stack([_T(0.3, 0.4, 0.0, 0.5), _T(2.0, 0.0, 0.0)])
    q2 = torch.zeros(2, 6)
    q1 = torch.full((2, 6), 0.1)
    q0 = torch.full((2, 6), 0.3)
    r = compute_rewards(T_ee, T_t, q0, q1, q2)
    torch.testing.assert_close(r["position"], torch.tensor([0.75, 0.0]))  # 1 - 0.25; clipped at |d|^2 = 4
    torch.testing.assert_close(r["orientation"], torch.tensor([0.5, 1.0]))  # 1 - 0.5 rad; aligned
    torch.testing.assert_close(r["smoothness_1"], torch.full((2,), -1e-3 * 6 * 0.2**2))
    torch.testing.assert_close(r["smoothness_2"], torch.full((2,), -1e-4 * 6 * 0.1**2))


def test_speed_and_tool_costs_hand_computed() -> None:
    v = torch.tensor([[0.3, 0.4, 0.0], [0.3, 0.41, 0.0]])
    assert C.ee_speed_violation(v, 0.5).tolist() == [False, True]
    dq_max = torch.tensor([2.0, 3.0])
    dq = torch.tensor([[1.6, -2.4], [1.0, -2.41]])
    assert C.joint_speed_violation(dq, dq_max, 0.8).tolist() == [False, True]
    corner = torch.tensor([[0.02] + [1.0] * 7, [0.03] * 8, [0.02] + [1.0] * 7])
    prot = torch.tensor([True, True, False])
    assert C.tool_violation(corner, prot, 0.05).tolist() == [True, False, False]


def test_self_collision_hand_made_pairs() -> None:
    p0 = torch.tensor([[[0.0, 0, 0], [0.0, 0.1, 0], [5.0, 0, 0]]])
    p1 = torch.tensor([[[1.0, 0, 0], [1.0, 0.1, 0], [6.0, 0, 0]]])
    r = torch.tensor([0.04, 0.04, 0.04])
    assert C.self_collision(p0, p1, r, torch.tensor([[0, 2], [1, 2]])).tolist() == [False]
    assert C.self_collision(p0, p1, r, torch.tensor([[0, 1]])).tolist() == [False]  # 0.1 apart > 0.04 + 0.04
    r2 = torch.tensor([0.04, 0.07, 0.04])
    assert C.self_collision(p0, p1, r2, torch.tensor([[0, 1]])).tolist() == [True]  # 0.1 < 0.04 + 0.07


def test_capsule_clearance_matches_sampling(tiny_world: BatchedWorld) -> None:
    w = tiny_world
    a, b, _ = w._capsules(w.q)
    on = torch.ones(w.num_envs, 1, dtype=torch.bool)
    box = _prism([torch.full((w.num_envs, 1), v) for v in (0.35, -0.1, 0.3, 0.05, 0.05, 0.0, 0.2, 0.2)])
    d = C.capsule_clearance(a, b, w.cap_r, box, on, w.fixtures, w.fixture_mask)
    t = torch.linspace(0, 1, 4001)
    pts = a[:, :, None] + t[None, None, :, None] * (b - a)[:, :, None]  # (N, C, S, 3)
    ref = C.scene_sdf(pts.reshape(w.num_envs, -1, 3), box, on, w.fixtures).reshape(pts.shape[:3])
    base = ~w.fixture_mask[:, 0]  # the base capsule ignores the table
    ref_obst = C.scene_sdf(pts.reshape(w.num_envs, -1, 3), box, on, w.fixtures[:0]).reshape(pts.shape[:3])
    ref = torch.where(base[None, :, None], ref_obst, ref).amin(-1) - w.cap_r
    near = ref < 0.1  # exact below exact_within = 0.1 m, a lower bound above
    assert bool(near.any()) and bool((~near).any())
    torch.testing.assert_close(d[near], ref[near], atol=2e-4, rtol=0)
    assert bool((d <= ref + 2e-4).all()) and bool((d >= torch.clamp(ref, max=0.1) - 2e-4).all())


def test_obstacle_on_the_arm_is_a_collision(tiny_world: BatchedWorld) -> None:
    w = tiny_world
    a, b, T_we = w._capsules(w.q)
    mid = (a[:, 2] + b[:, 2]) / 2  # upper arm
    N = w.num_envs
    w.obst = _prism(
        [mid[:, 0:1], mid[:, 1:2]] + [torch.full((N, 1), v) for v in (0.0, 0.05, 0.05, 0.0, 0.5, 0.5)]
    )
    w.obst = torch.cat([w.obst, torch.zeros(N, w.K - 1, 9)], 1)
    w.obst_vel = torch.zeros(N, w.K, 2)
    w.obst_on = torch.zeros(N, w.K, dtype=torch.bool)
    w.obst_on[:, 0] = True
    out = w.step(w.q.clone())
    assert bool((out.costs[:, 0] == 1).all())
    assert bool(out.dones.all()) and not bool(out.timeouts.any())  # terminate_on_collision


def test_obstacle_at_the_tool_is_a_violation_only_in_protective_mode(tiny_world: BatchedWorld) -> None:
    w = tiny_world
    _, _, T_we = w._capsules(w.q)
    corner = (T_we[:, :3, :3] @ w.tool.corners()[:, 0, :, None]).squeeze(-1) + T_we[:, :3, 3]
    N = w.num_envs
    # a thin post 1 cm around the first corner (the arm stays clear of it)
    h = corner[:, 2:3] / 2 + 0.0125
    post = _prism(
        [corner[:, 0:1], corner[:, 1:2]] + [torch.full((N, 1), v) for v in (0.0, 0.0, 0.0, 0.01)] + [h, h]
    )
    w.obst = torch.cat([post, torch.zeros(N, w.K - 1, 9)], 1)
    w.obst_vel = torch.zeros(N, w.K, 2)
    w.obst_on = torch.zeros(N, w.K, dtype=torch.bool)
    w.obst_on[:, 0] = True
    w.mode = torch.tensor([1.0, 0.0, 1.0, 0.0])
    out = w.step(w.q.clone())
    assert out.costs[:, 1].tolist() == [1.0, 0.0, 1.0, 0.0]
    assert bool((out.info["tool_clearance"] < w.res / 2).all())


def test_clearances_against_sampling(tiny_world: BatchedWorld) -> None:
    """world.clearances(): body capsules to the obstacles only (sampled segments, fixtures left out) and
    the tool box corners to obstacles and fixtures (the corner SDF)."""
    w = tiny_world
    N = w.num_envs
    a, b, T_we = w._capsules(w.q)
    mid = (a[:, 2] + b[:, 2]) / 2
    box = _prism(
        [mid[:, 0:1] + 0.12, mid[:, 1:2]] + [torch.full((N, 1), v) for v in (0.3, 0.04, 0.04, 0.0, 0.4, 0.5)]
    )
    w.obst = torch.cat([box, torch.zeros(N, w.K - 1, 9)], 1)
    w.obst_on = torch.zeros(N, w.K, dtype=torch.bool)
    w.obst_on[:, 0] = True
    body, tool = w.clearances()
    t = torch.linspace(0, 1, 4001)
    pts = a[:, :, None] + t[None, None, :, None] * (b - a)[:, :, None]
    ref = C.scene_sdf(pts.reshape(N, -1, 3), w.obst, w.obst_on, w.fixtures[:0]).reshape(pts.shape[:3])
    ref = (ref.amin(-1) - w.cap_r).amin(-1)
    near = ref < 0.1
    assert bool(near.any())
    torch.testing.assert_close(body[near], ref[near], atol=2e-4, rtol=0)
    corners = (T_we[:, None, :3, :3] @ w.tool.corners()[..., None]).squeeze(-1) + T_we[:, None, :3, 3]
    ref_t = C.scene_sdf(corners, w.obst, w.obst_on, w.fixtures).amin(-1)
    torch.testing.assert_close(tool, ref_t, atol=1e-5, rtol=0)
