"""The held occupancy memory (``memory_hold``): by hand, in the training rollouts, in the policy's
observer and in the runtime controller."""

from __future__ import annotations

import numpy as np
import torch

from toolaware_core.perception.config import PerceptionConfig
from toolaware_core.perception.data import NominalRollouts
from toolaware_core.perception.memory import memory_holds, next_memory
from toolaware_core.perception.model import FrozenPerception, PerceptionModel
from toolaware_core.perception.voxelizer import UNSEEN
from toolaware_core.workcell import Workcell
from toolaware_core.world import BatchedWorld
from toolaware_core.world.config import WorldConfig

HOLD = PerceptionConfig(visibility_input=True, memory_hold=True)


def test_next_memory_by_hand() -> None:
    occ = torch.tensor([0.9, 0.2, 0.7, 0.1])
    vox = torch.tensor([1.0, 0.0, UNSEEN, UNSEEN])
    mem = torch.tensor([0.1, 0.8, 0.3, 0.6])
    torch.testing.assert_close(next_memory(True, occ, vox, mem), torch.tensor([0.9, 0.2, 0.3, 0.6]))
    assert next_memory(False, occ, vox, mem) is occ


def test_memory_holds_reads_the_config(tiny_workcell: Workcell) -> None:
    m = PerceptionModel.from_workcell(tiny_workcell, HOLD).eval()
    assert memory_holds(m) and memory_holds(FrozenPerception(m))
    # opt-in (docs/perception.md, session 17)
    assert not memory_holds(PerceptionModel.from_workcell(tiny_workcell))
    # a bundle's config from before the field: off, as it was measured
    legacy = {
        k: v for k, v in PerceptionConfig().to_dict().items() if k not in ("memory_hold", "visibility_input")
    }
    old = PerceptionConfig.from_dict(legacy)
    assert not old.memory_hold and not old.visibility_input


def test_rollout_memory_holds_the_hidden_cells(tiny_workcell: Workcell) -> None:
    torch.manual_seed(0)
    model = PerceptionModel.from_workcell(tiny_workcell, HOLD).eval()
    world = BatchedWorld(tiny_workcell, 4, "cpu", seed=5, config=WorldConfig(target_pool=16))
    batch = NominalRollouts(world).collect(model, 5)
    hidden = 0
    with torch.no_grad():
        for t in range(5):
            vox, mem = batch.voxels[t].float(), batch.memory[t].float()
            pred = model(vox, mem, batch.proprio[t]).occupancy()
            for n in range(4):
                nxt = batch.memory[t + 1, n].float()
                if batch.done[t, n]:
                    assert torch.all(nxt == 0)
                    continue
                seen = vox[n] >= 0
                torch.testing.assert_close(nxt[seen], pred[n][seen], atol=1e-3, rtol=0)
                torch.testing.assert_close(nxt[~seen], mem[n][~seen], atol=1e-3, rtol=0)
                hidden += int((~seen).sum())
    assert hidden > 0


def test_observer_memory_holds_the_hidden_cells(tiny_workcell: Workcell) -> None:
    from toolaware_core.policy.observer import PerceptionMemory

    torch.manual_seed(1)
    model = PerceptionModel.from_workcell(tiny_workcell, HOLD).eval()
    world = BatchedWorld(tiny_workcell, 3, "cpu", seed=2)
    obs = world.reset()
    pm = PerceptionMemory(model, 3, tiny_workcell.grid_shape, "cpu")
    for _ in range(3):
        before = pm.memory.clone()
        got = pm.observe(obs.voxels, obs.proprio)
        seen = obs.voxels >= 0
        assert (~seen).any()
        torch.testing.assert_close(pm.memory[seen], got.occupancy[seen])
        torch.testing.assert_close(pm.memory[~seen], before[~seen])
        obs = world.step(world.nominal_action()).obs


def test_controller_memory_holds_the_hidden_cells(workcell: Workcell) -> None:
    from toolaware_core.control.bench import bench_frames
    from toolaware_core.control.controller import ControllerConfig, ToolAwareController
    from toolaware_core.perception.bundle import ModelBundle

    b = ModelBundle.untrained(workcell, HOLD, seed=2)
    depth, _ = bench_frames(workcell, 1)[0]
    for freeze in (False, True):
        c = ToolAwareController(workcell, b, config=ControllerConfig(freeze=freeze, critic_threshold=2.0))
        assert c._memory_hold
        q = c.kin.chain.q_home.copy()
        c.reset(q)
        c._prev_occ = torch.full_like(c._prev_occ, 0.37)  # a memory to keep
        c.step(None, q, np.zeros(6), c.kin.fk(q), stamp=0.0, now=0.0, depth=depth)
        mem = c._prev_occ[0].numpy()
        hidden = np.isclose(mem, 0.37)
        assert hidden.sum() > 100  # the cells the camera does not see kept the memory
        assert np.allclose(mem[~hidden], c._occ_np[~hidden])
