"""Perceived clearances (per capsule and tool box) against a brute-force loop over the voxel centres."""

from __future__ import annotations

import numpy as np
import torch

from toolaware_core.perception.clearance import ClosingSpeed, clearance_dim, perceived_clearances
from toolaware_core.perception.self_geometry import SelfDistance, voxel_centres_world
from toolaware_core.robot import load_chain
from toolaware_core.workcell import Workcell

from .test_self_geometry import _box_sdf, _point_segment, _proprio


def _reference(chain, q, size, offset, cells, grids, voxels, inner, far, low) -> np.ndarray:
    """The features by their definition, cell by cell with numpy (capsules from the chain's own FK)."""
    seg = chain.capsule_segments(q)
    T_bf = chain.link_pose(q, chain.ee_frame)
    C = len(chain.capsules)
    d = np.zeros((C + 1, len(cells)))
    for k, p in enumerate(cells):
        for i, c in enumerate(chain.capsules):
            d[i, k] = _point_segment(p, seg[i, 0], seg[i, 1]) - c.radius
        local = T_bf[:3, :3].T @ (p - T_bf[:3, 3]) - np.asarray(offset)
        d[C, k] = _box_sdf(local, np.asarray(size) / 2)
    out = []
    for g in grids:  # predicted now, then the memory
        hit = g.reshape(-1) > 0.5
        out.append(np.where(hit[None], d, far).min(-1))
    d_self = d.min(0)
    hit = (voxels.reshape(-1) > 0.5) & (d_self > inner)
    out.append(np.where(hit[None], d, far).min(-1))
    return np.clip(np.concatenate(out), -low, far)


def test_perceived_clearances_match_brute_force(tiny_workcell: Workcell) -> None:
    chain = load_chain(tiny_workcell)
    sd = SelfDistance.from_workcell(tiny_workcell, chain)
    cells = voxel_centres_world(tiny_workcell).reshape(-1, 3)  # base = world in this cell
    shape = tiny_workcell.grid_shape
    rng = np.random.default_rng(3)
    size, offset = (0.1, 0.14, 0.12), (0.01, -0.02, 0.08)
    for trial in range(3):
        q = chain.q_home + rng.uniform(-0.8, 0.8, chain.nq)
        pr = _proprio(chain, q, size, offset)
        occ = rng.uniform(0, 1, shape) * (rng.uniform(0, 1, shape) < 0.2)
        prev = rng.uniform(0, 1, shape) * (rng.uniform(0, 1, shape) < 0.2)
        vox = (rng.uniform(0, 1, shape) < 0.3).astype(np.float32)
        if trial == 2:  # nothing anywhere: every feature is "far"
            occ, prev, vox = np.zeros(shape), np.zeros(shape), np.zeros(shape, np.float32)
        t = lambda a: torch.as_tensor(a, dtype=torch.float32)[None]  # noqa: E731
        got = perceived_clearances(sd, t(vox), t(prev), t(occ), pr, inner_m=0.055, far_m=0.3, clip_low_m=0.05)
        assert got.shape == (1, clearance_dim(len(chain.capsules)))
        ref = _reference(chain, q, size, offset, cells, (occ, prev), vox, 0.055, 0.3, 0.05)
        np.testing.assert_allclose(got[0].numpy(), ref, atol=2e-4)
        if trial == 2:
            assert np.all(ref == 0.3)
        else:
            assert ref.min() < 0.3  # some cell was near some link


def test_capsule_parts_reduce_to_parts(tiny_workcell: Workcell) -> None:
    sd = SelfDistance.from_workcell(tiny_workcell)
    chain = load_chain(tiny_workcell)
    pr = _proprio(chain, chain.q_home + 0.3, (0.1, 0.1, 0.1), (0.0, 0.0, 0.05))
    d_caps, d_tool = sd.capsule_parts(pr)
    d_body, d_tool2 = sd.parts(pr)
    assert d_caps.shape[1] == len(chain.capsules)
    torch.testing.assert_close(d_caps.amin(1), d_body)
    torch.testing.assert_close(d_tool, d_tool2)


def test_closing_speed_by_hand() -> None:
    """Two parts (C = 1), res 0.05 m, dt 0.02 s, tau 0.1 s (weight 0.2 a tick)."""
    import pytest

    from toolaware_core.errors import ToolawareError

    est = ClosingSpeed(2, 2, res_m=0.05, dt=0.02, tau_s=0.1)
    pred = torch.tensor([[0.20, 0.30], [0.10, 0.10]])
    mem = torch.tensor([[0.30, 0.30], [0.12, 0.10]])
    # the first update only sets the reference (an episode's first memory is empty)
    torch.testing.assert_close(est.update(pred, mem), torch.zeros(2, 2))
    # env 0: memory 0.30, pred 0.20 -> 0.1 m, clipped to one cell 0.05 m, / 0.02 s = 2.5 m/s, x 0.2
    # env 1: memory 0.12, pred 0.10 -> 0.02 m / 0.02 s = 1.0 m/s (closing), x 0.2; the tool part 0
    torch.testing.assert_close(est.update(pred, mem), torch.tensor([[0.5, 0.0], [0.2, 0.0]]))
    # env 1 moves away by 0.01 m: (0.8 x 0.2) + 0.2 x (-0.5) = 0.06; env 0 restarts
    pred2, mem2 = pred.clone(), mem.clone()
    pred2[1, 0], mem2[1, 0] = 0.11, 0.10
    est.reset(torch.tensor([True, False]))
    torch.testing.assert_close(est.update(pred2, mem2), torch.tensor([[0.0, 0.0], [0.06, 0.0]]))
    with pytest.raises(ToolawareError, match="allowed"):
        est.update(torch.zeros(2, 3), torch.zeros(2, 3))
    with pytest.raises(ToolawareError, match="tau_s"):
        ClosingSpeed(1, 2, 0.05, 0.02, tau_s=0.0)


def test_shelled_clearances_match_brute_force(tiny_workcell: Workcell) -> None:
    """The pred / memory pair of the closing speed: each grid's nearest cell (probability > 0.5) among
    those beyond the shell of body and tool box. In the numpy reference that is the "measured" rule
    (occupied and farther than the shell), applied to the grid in place of the input voxels."""
    from toolaware_core.perception.clearance import shelled_clearances

    chain = load_chain(tiny_workcell)
    sd = SelfDistance.from_workcell(tiny_workcell, chain)
    cells = voxel_centres_world(tiny_workcell).reshape(-1, 3)
    shape = tiny_workcell.grid_shape
    rng = np.random.default_rng(5)
    size, offset = (0.1, 0.14, 0.12), (0.01, -0.02, 0.08)
    C1 = len(chain.capsules) + 1
    for shell, dense in ((0.055, False), (0.1, False), (0.1, True)):
        q = chain.q_home + (0.0 if dense else rng.uniform(-0.8, 0.8, chain.nq))
        pr = _proprio(chain, q, size, offset)
        occ = np.ones(shape) if dense else rng.uniform(0, 1, shape) * (rng.uniform(0, 1, shape) < 0.3)
        prev = rng.uniform(0, 1, shape) * (rng.uniform(0, 1, shape) < 0.3)
        t = lambda a: torch.as_tensor(a, dtype=torch.float32)[None]  # noqa: E731
        pred, mem = shelled_clearances(sd, t(prev), t(occ), pr, shell_m=shell)
        for got, grid in ((pred, occ), (mem, prev)):
            ref = _reference(chain, q, size, offset, cells, (), grid, shell, 0.3, 0.05)
            np.testing.assert_allclose(got[0].numpy(), ref[:C1], atol=2e-4)
        if dense:  # every cell occupied: the shell leaves the nearest ones out
            unshelled = _reference(chain, q, size, offset, cells, (occ,), np.zeros(shape), shell, 0.3, 0.05)
            assert np.any(pred[0].numpy() > unshelled[:C1] + 1e-3)


def test_closing_speed_resets_after_an_update_in_inference_mode() -> None:
    """The runtime controller updates the estimate under ``torch.inference_mode`` and resets it between
    ticks, outside: the reset must not write those tensors in place (torch refuses), and it restarts the
    estimate (speed 0, the next update only sets the reference)."""
    import torch

    from toolaware_core.perception.clearance import ClosingSpeed

    cs = ClosingSpeed(2, 3, 0.05, 0.02)
    with torch.inference_mode():
        cs.update(torch.full((2, 3), 0.2), torch.full((2, 3), 0.2))
        cs.update(torch.full((2, 3), 0.19), torch.full((2, 3), 0.2))
    assert float(cs.speed.abs().max()) > 0
    cs.reset()
    assert float(cs.speed.abs().max()) == 0
    assert (
        float(cs.update(torch.full((2, 3), 0.1), torch.full((2, 3), 0.2)).abs().max()) == 0
    )  # reference only
    with torch.inference_mode():
        cs.update(torch.full((2, 3), 0.19), torch.full((2, 3), 0.2))
    cs.reset(torch.tensor([True, False]))
    assert float(cs.speed[0].abs().max()) == 0 and float(cs.speed[1].abs().max()) > 0
