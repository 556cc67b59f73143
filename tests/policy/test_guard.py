"""The switch guard: the runtime's one-env guard agrees with the batched one on the same states."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.perception.features import MODE_PROTECTIVE, proprio_dim
from toolaware_core.policy.guard import GUARD_TEACHER, RuntimeGuard, SwitchGuard
from toolaware_core.workcell import Workcell
from toolaware_core.workcell.schema import ToolBox
from toolaware_core.world import BatchedWorld, WorldConfig

from .reach_world import TinyPerception


def test_runtime_guard_matches_the_batched_guard(tiny_workcell: Workcell) -> None:
    """Eight states of a batched world (random joints, targets, tool boxes and modes; a random 4 % of the
    cells predicted occupied): the one-env runtime guard, given each state as the controller has it
    (joints, target pose, tool box, mode), fires exactly where the batched guard does, on both the
    first tick (no closing speed yet) and a second one with other cells; both answers occur."""
    wc = dataclasses.replace(
        tiny_workcell, obstacles=dataclasses.replace(tiny_workcell.obstacles, count_min=0, count_max=0)
    )
    n = 8
    world = BatchedWorld(wc, n, seed=4, config=WorldConfig(target_pool=64, labels=False))
    obs = world.reset(seed=4)
    model = TinyPerception(proprio_dim(world.nq), workcell=wc)
    bound = 0.95 * 0.8 * torch.as_tensor(world.chain.dq_max).float() * world.dt
    batched = SwitchGuard(world, model, wc, bound)
    runtime = [RuntimeGuard(wc, model, bound) for _ in range(n)]
    gen = torch.Generator().manual_seed(0)
    fired: list[bool] = []
    for tick in range(2):
        occ = (torch.rand(n, *wc.grid_shape, generator=gen) < 0.04).float()
        pe = (obs.T_base_ee[:, :3, 3] - obs.T_base_target[:, :3, 3]).norm(dim=-1)
        want = batched.unsafe(occ, obs.proprio, obs.q, obs.mode, world.nominal_action(), pe,
                              reset=torch.full((n,), tick == 0))  # fmt: skip
        for i in range(n):
            box = ToolBox(
                size=tuple(float(v) for v in world.tool.size[i]),  # type: ignore[arg-type]
                offset=tuple(float(v) for v in world.tool.offset[i]),  # type: ignore[arg-type]
            )
            mode = "protective" if float(obs.mode[i]) == MODE_PROTECTIVE else "engage"
            got = runtime[i].unsafe(
                occ[i : i + 1],
                obs.proprio[i : i + 1],
                obs.q[i].numpy(),
                obs.T_base_target[i].numpy(),
                box,
                mode,
            )
            assert got == bool(want[i]), (tick, i)
            fired.append(got)
        obs = world.step(world.nominal_action()).obs
    assert any(fired) and not all(fired)
    with pytest.raises(ToolawareError, match="guard cost"):
        SwitchGuard(world, model, wc, bound, GUARD_TEACHER, cost=float("nan"))


def test_guard_hold_by_hand(tiny_workcell: Workcell, monkeypatch: pytest.MonkeyPatch) -> None:
    """``hold_s`` = two ticks: a firing keeps the guard on for the next two ticks; a new episode (reset)
    ends the hold at once. The costs are scripted per tick (one env fires, the other never)."""
    world = BatchedWorld(tiny_workcell, 2, seed=1, config=WorldConfig(target_pool=64, labels=False))
    obs = world.reset(seed=1)
    model = TinyPerception(proprio_dim(world.nq), workcell=tiny_workcell)
    bound = 0.95 * 0.8 * torch.as_tensor(world.chain.dq_max).float() * world.dt
    g = SwitchGuard(world, model, tiny_workcell, bound, cost=0.5, hold_s=2 * world.dt)
    fires = [1, 0, 0, 0, 1, 0, 0]
    resets = [0, 0, 0, 0, 0, 1, 0]
    costs = iter(torch.tensor([[f, 0.0]], dtype=torch.float32)[0] for f in fires)
    monkeypatch.setattr(g.teacher, "nominal_cost", lambda *a, **k: next(costs))
    occ = torch.zeros(2, *tiny_workcell.grid_shape)
    pe = torch.ones(2)
    on = [
        g.unsafe(
            occ, obs.proprio, obs.q, obs.mode, obs.q, pe, reset=torch.tensor([bool(r), bool(r)])
        ).tolist()
        for r in resets
    ]
    assert [o[0] for o in on] == [True, True, True, False, True, False, False]
    assert not any(o[1] for o in on)
    with pytest.raises(ToolawareError, match="hold_s"):
        SwitchGuard(world, model, tiny_workcell, bound, hold_s=-1.0)


def test_runtime_guard_with_near_points_matches_the_batched_guard(tiny_workcell: Workcell) -> None:
    """With no cell predicted occupied, the guards see only the measured obstacle returns next to the
    robot. The runtime guard gets, as its cloud, the batched world's kept returns plus points on the
    robot's own capsule surfaces (which its filter must remove): it fires exactly where the batched guard
    does, and the returns alone make it fire somewhere."""
    from toolaware_core.perception.near_points import NearPointsConfig

    n = 8
    npc = NearPointsConfig()
    world = BatchedWorld(
        tiny_workcell, n, seed=6, config=WorldConfig(target_pool=64, labels=False, near_points=npc)
    )
    obs = world.reset(seed=6)
    model = TinyPerception(proprio_dim(world.nq), workcell=tiny_workcell)
    bound = 0.95 * 0.8 * torch.as_tensor(world.chain.dq_max).float() * world.dt
    batched = SwitchGuard(world, model, tiny_workcell, bound)
    # the cloud holds only already-checked returns: the runtime filter's own speckle check is off, so a
    # kept return whose neighbour was not among the world's 64 stays kept
    rt_npc = dataclasses.replace(npc, min_neighbours=0)
    runtime = [RuntimeGuard(tiny_workcell, model, bound, near_points=rt_npc) for _ in range(n)]
    occ = torch.zeros(n, *tiny_workcell.grid_shape)
    fired: list[bool] = []
    for tick in range(6):
        pe = (obs.T_base_ee[:, :3, 3] - obs.T_base_target[:, :3, 3]).norm(dim=-1)
        want = batched.unsafe(occ, obs.proprio, obs.q, obs.mode, world.nominal_action(), pe,
                              reset=torch.full((n,), tick == 0), near_points=obs.near_points)  # fmt: skip
        a, b, _ = world.capsules_at(obs.q)
        for i in range(n):
            kept = obs.near_points[i][torch.isfinite(obs.near_points[i]).all(-1)]
            on_robot = (a[i] + b[i]) / 2 + world.cap_r[:, None] * torch.tensor([[0.0, 0.0, 1.0]])
            cloud = torch.cat([kept, on_robot]).numpy()
            box = ToolBox(
                size=tuple(float(v) for v in world.tool.size[i]),  # type: ignore[arg-type]
                offset=tuple(float(v) for v in world.tool.offset[i]),  # type: ignore[arg-type]
            )
            mode = "protective" if float(obs.mode[i]) == MODE_PROTECTIVE else "engage"
            if tick == 0:
                runtime[i].reset()
            got = runtime[i].unsafe(
                occ[i : i + 1], obs.proprio[i : i + 1], obs.q[i].numpy(), obs.T_base_target[i].numpy(),
                box, mode, points=cloud,
            )  # fmt: skip
            assert got == bool(want[i]), (tick, i)
            fired.append(got)
        obs = world.step(world.nominal_action()).obs
    assert any(fired)
