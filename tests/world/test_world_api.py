"""BatchedWorld keeps the contract of docs/interfaces.md: shapes, dtypes, auto-reset, determinism."""

from __future__ import annotations

import math
import subprocess
import sys

import torch

from toolaware_core.perception.features import JOINT_HISTORY, proprio_dim
from toolaware_core.workcell import Workcell
from toolaware_core.world import COST_NAMES, REWARD_NAMES, BatchedWorld

from .conftest import SMALL


def test_reset_and_step_shapes(tiny_world: BatchedWorld) -> None:
    w = tiny_world
    N, nq = w.num_envs, w.nq
    grid = w.workcell.grid_shape
    obs = w.reset(seed=1)
    assert obs.voxels.shape == (N, *grid) and obs.voxels.dtype == torch.float32
    assert obs.q.shape == (N, nq) and obs.q_hist.shape == (N, JOINT_HISTORY, nq)
    assert obs.T_base_ee.shape == (N, 4, 4) and obs.T_base_target.shape == (N, 4, 4)
    assert obs.proprio.shape == (N, proprio_dim(nq))
    assert bool(obs.new_frame.all())
    assert set(obs.mode.tolist()) <= {0.0, 1.0}
    out = w.step(w.nominal_action())
    assert out.costs.shape == (N, len(COST_NAMES))
    assert set(out.costs.unique().tolist()) <= {0.0, 1.0}
    assert tuple(out.rewards) == REWARD_NAMES
    torch.testing.assert_close(out.reward, sum(out.rewards.values()))
    assert out.dones.dtype == torch.bool and out.timeouts.dtype == torch.bool
    lab = out.labels
    assert lab.occupancy.shape == (N, *grid) and lab.occupancy.dtype == torch.bool
    assert lab.visible.shape == (N, *grid) and lab.esdf.dtype == torch.float32
    torch.testing.assert_close(lab.occupancy, lab.esdf < w.res * math.sqrt(3) / 2)
    # camera every other tick by default
    assert not bool(out.obs.new_frame.any())
    assert bool(w.step(w.nominal_action()).obs.new_frame.all())


def test_seed_gives_the_same_rollout_on_cpu(tiny_workcell: Workcell) -> None:
    def roll() -> list[torch.Tensor]:
        w = BatchedWorld(tiny_workcell, 3, seed=5, config=SMALL)
        outs = []
        for _ in range(6):
            o = w.step(w.nominal_action())
            outs += [o.obs.voxels, o.obs.q, o.costs, o.reward, o.labels.esdf]
        return outs

    for a, b in zip(roll(), roll()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_timeout_auto_resets(tiny_world: BatchedWorld) -> None:
    w = tiny_world
    w.steps[:] = w.episode_steps - 1
    target_before = w.T_base_target.clone()
    out = w.step(w.nominal_action())
    assert bool(out.dones.all()) and bool(out.timeouts.all())
    assert bool((w.steps == 0).all())
    assert not torch.allclose(out.obs.T_base_target, target_before)
    # the new episode starts at rest with a full joint history of its start configuration
    torch.testing.assert_close(out.obs.dq, torch.zeros_like(out.obs.dq))
    torch.testing.assert_close(out.obs.q_hist[:, 0], out.obs.q_hist[:, -1])


def test_staggered_time_limits_cut_only_the_current_episodes(tiny_world: BatchedWorld) -> None:
    w = tiny_world
    assert bool((w.time_limit == w.episode_steps).all())
    w.stagger_time_limits(torch.Generator().manual_seed(3))
    lim = w.time_limit.clone()
    assert int(lim.min()) >= 1 and int(lim.max()) <= w.episode_steps and lim.unique().numel() > 1
    # envs 0, 1 reach their cut limit on this tick, envs 2, 3 one tick later
    w.time_limit = torch.tensor([5, 9, 12, 30])
    w.steps = torch.tensor([4, 8, 10, 28])
    hold = w.q.clone()
    out = w.step(hold)
    assert out.timeouts.tolist() == [True, True, False, False]
    # the new episodes get the full limit; the others keep theirs until they end
    assert w.time_limit.tolist() == [w.episode_steps, w.episode_steps, 12, 30]
    assert w.steps.tolist()[:2] == [0, 0]
    out = w.step(w.q.clone())
    assert out.timeouts.tolist() == [False, False, True, True]
    assert bool((w.time_limit == w.episode_steps).all())


def test_fixed_mode(tiny_workcell: Workcell) -> None:
    w = BatchedWorld(tiny_workcell, 4, seed=0, mode=1.0, config=SMALL)
    assert bool((w.reset().mode == 1.0).all())


def test_world_runs_without_pinocchio_trimesh() -> None:
    code = (
        "import sys\n"
        "for m in ('pinocchio', 'yourdfpy', 'trimesh', 'mujoco', 'warp', 'gymnasium'): sys.modules[m] = None\n"
        "import dataclasses, torch\n"
        "from toolaware_core.workcell import load_workcell\n"
        "from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH\n"
        "from toolaware_core.world import BatchedWorld, WorldConfig\n"
        "wc = load_workcell(DEFAULT_WORKCELL_PATH)\n"
        "cams = tuple(dataclasses.replace(c, resolution=(64, 48)) for c in wc.cameras)\n"
        "w = BatchedWorld(dataclasses.replace(wc, cameras=cams), 2, config=WorldConfig(target_pool=16))\n"
        "print(w.step(w.nominal_action()).costs.shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "torch.Size([2, 4])" in out.stdout


def test_every_shipped_workcell_steps(any_workcell_path) -> None:  # type: ignore[no-untyped-def]
    import dataclasses

    from toolaware_core.workcell import load_workcell

    wc = load_workcell(any_workcell_path)
    cams = tuple(dataclasses.replace(c, resolution=(80, 60)) for c in wc.cameras)
    w = BatchedWorld(dataclasses.replace(wc, cameras=cams), 2, seed=0, config=SMALL)
    for _ in range(3):
        out = w.step(w.nominal_action())
    assert out.obs.voxels.shape == (2, *wc.grid_shape)
    assert w.rays_per_frame > 0 and bool(torch.isfinite(out.reward).all())
