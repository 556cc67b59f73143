"""CPU env blocks (``perception/blocks.py``): a large batch run in blocks computes what one pass does,
gradients included."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from toolaware_core.perception import blocks
from toolaware_core.perception.blocks import cpu_blocks
from toolaware_core.perception.config import PerceptionConfig
from toolaware_core.perception.model import PerceptionModel
from toolaware_core.perception.self_geometry import SelfDistance
from toolaware_core.workcell import Workcell

N = 2 * blocks.CPU_BLOCK_ENVS + 7  # three blocks, the last one short


def test_cpu_blocks_cover_the_batch() -> None:
    cpu = torch.device("cpu")
    assert cpu_blocks(blocks.CPU_BLOCK_ENVS, cpu) is None
    assert cpu_blocks(N, torch.device("cuda")) is None
    got = cpu_blocks(N, cpu)
    assert got is not None and len(got) == 3
    assert torch.equal(torch.cat([torch.arange(N)[b] for b in got]), torch.arange(N))


def _with_self_distance(wc: Workcell) -> tuple[PerceptionModel, SelfDistance]:
    model = PerceptionModel.from_workcell(wc)
    assert model.self_distance is not None
    return model, model.self_distance


def _inputs(model: PerceptionModel) -> tuple[torch.Tensor, ...]:
    g = model.grid_shape
    torch.manual_seed(3)
    vox = (torch.rand(N, *g) > 0.85).float()
    vox[torch.rand(N, *g) > 0.8] = -1.0  # unseen cells
    mem = torch.rand(N, *g)
    pro = torch.randn(N, model.proprio_dim) * 0.3
    sd = model.self_distance
    assert sd is not None
    pro[:, sd.size_slice] = 0.08
    lag = (torch.rand(N, sd.cells.shape[0]) > 0.9).float()
    return vox, mem, pro, lag


@pytest.mark.parametrize(
    "config",
    [PerceptionConfig(), PerceptionConfig(critic_motion=True, visibility_input=True)],
    ids=["default", "motion+visibility"],
)
def test_blocked_forward_equals_one_pass(
    tiny_workcell: Workcell, monkeypatch: pytest.MonkeyPatch, config: PerceptionConfig
) -> None:
    torch.manual_seed(0)
    model = PerceptionModel.from_workcell(tiny_workcell, config)
    vox, mem, pro, lag = _inputs(model)

    def run() -> tuple[dict[str, torch.Tensor], list[torch.Tensor]]:
        model.zero_grad()
        out = model(vox, mem, pro, lag)
        (out.occ_logits.square().mean() + out.v_body_logit.sum() + out.v_tool_logit.sum()).backward()
        vals = {f.name: getattr(out, f.name).detach() for f in dataclasses.fields(out)}
        return vals, [p.grad.clone() for p in model.parameters() if p.grad is not None]

    blocked, g_blocked = run()
    monkeypatch.setattr(blocks, "CPU_BLOCK_ENVS", 10**6)
    assert cpu_blocks(N, torch.device("cpu")) is None
    whole, g_whole = run()
    for k, v in whole.items():
        torch.testing.assert_close(blocked[k], v, rtol=1e-5, atol=1e-5, msg=k)
    assert len(g_blocked) == len(g_whole) > 0
    for a, b in zip(g_blocked, g_whole, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_blocked_capsule_distances_equal_one_pass(
    tiny_workcell: Workcell, monkeypatch: pytest.MonkeyPatch
) -> None:
    model, sd = _with_self_distance(tiny_workcell)
    _, _, pro, _ = _inputs(model)
    with torch.no_grad():
        caps, tool = sd.capsule_parts(pro)
        monkeypatch.setattr(blocks, "CPU_BLOCK_ENVS", 10**6)
        caps1, tool1 = sd.capsule_parts(pro)
    assert caps.shape == (N, sd.cap_len.shape[0], sd.cells.shape[0])
    torch.testing.assert_close(caps, caps1, rtol=0, atol=1e-6)
    torch.testing.assert_close(tool, tool1, rtol=0, atol=1e-6)


def test_blocked_clearance_inputs_equal_one_pass(
    tiny_workcell: Workcell, monkeypatch: pytest.MonkeyPatch
) -> None:
    from toolaware_core.perception.clearance import clearance_inputs, perceived_clearances, shelled_clearances

    model, sd = _with_self_distance(tiny_workcell)
    vox, mem, pro, _ = _inputs(model)
    occ = torch.rand_like(mem)
    clr, shelled = clearance_inputs(sd, vox.clamp_min(0), mem, occ, pro, clearance=True, shelled=True)
    assert shelled is not None
    monkeypatch.setattr(blocks, "CPU_BLOCK_ENVS", 10**6)
    torch.testing.assert_close(
        clr, perceived_clearances(sd, vox.clamp_min(0), mem, occ, pro), rtol=0, atol=1e-6
    )
    for a, b in zip(shelled, shelled_clearances(sd, mem, occ, pro), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    none, only = clearance_inputs(sd, vox, mem, occ, pro, clearance=False, shelled=True)
    assert none is None and only is not None
