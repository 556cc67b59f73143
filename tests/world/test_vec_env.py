"""The gymnasium-style vector env wraps the world without gymnasium."""

from __future__ import annotations

import torch

from toolaware_core.world import BatchedWorld
from toolaware_core.world.vec_env import BatchedWorldVecEnv


def test_vec_env_reset_and_step(tiny_world: BatchedWorld) -> None:
    env = BatchedWorldVecEnv(tiny_world)
    obs, info = env.reset(seed=3)
    assert obs["voxels"].shape == (4, *tiny_world.grid_shape)
    assert "labels" in info
    q0 = tiny_world.q.clone()
    a = torch.full((4, tiny_world.nq), 0.01)
    obs, rew, term, trunc, info = env.step(a)
    assert rew.shape == (4,) and term.dtype == torch.bool and trunc.dtype == torch.bool
    assert {"cost_collision", "cost_tool_violation", "cost_ee_speed", "cost_joint_speed"} <= set(info)
    assert bool((tiny_world.q != q0).any())  # the residual moved the joints
    env.close()


def test_snapshot_writes_a_png(tiny_workcell, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from toolaware_core.world.snapshot import world_snapshot

    path = world_snapshot(tiny_workcell, tmp_path, seed=1, steps=2)
    assert path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
