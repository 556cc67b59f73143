"""The critic's proximity features against a brute-force loop, and old bundles loading without them."""

from __future__ import annotations

import numpy as np
import torch

from toolaware_core.perception.config import PerceptionConfig
from toolaware_core.perception.model import PerceptionModel
from toolaware_core.workcell.io import load_workcell
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH


def _model() -> PerceptionModel:
    wc = load_workcell(DEFAULT_WORKCELL_PATH)
    torch.manual_seed(0)
    return PerceptionModel.from_workcell(wc, PerceptionConfig(proximity_radii_m=(0.05, 0.15))).eval()


def test_proximity_features_match_brute_force() -> None:
    m = _model()
    n, g = 3, m.grid_shape
    gen = torch.Generator().manual_seed(1)
    logits = torch.randn(n, *g, generator=gen) * 3
    proprio = torch.randn(n, m.proprio_dim, generator=gen) * 0.5
    assert m.self_distance is not None
    d_body, d_tool = m.self_distance.parts(proprio)
    got = m.proximity_features(logits, d_body, d_tool).numpy()
    p = 1 / (1 + np.exp(-logits.reshape(n, -1).numpy().astype(np.float64)))
    db, dt = d_body.numpy(), d_tool.numpy()
    want = np.zeros((n, 4))
    for i in range(n):
        for k, r in enumerate((0.05, 0.15)):
            for j in range(p.shape[1]):
                if db[i, j] < r:
                    want[i, k] = max(want[i, k], p[i, j])
                if dt[i, j] < r:
                    want[i, 2 + k] = max(want[i, 2 + k], p[i, j])
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_self_channel_is_the_min_of_the_parts() -> None:
    m = _model()
    assert m.self_distance is not None
    proprio = torch.randn(2, m.proprio_dim) * 0.5
    d_body, d_tool = m.self_distance.parts(proprio)
    full = m.self_distance(proprio).reshape(2, -1)
    torch.testing.assert_close(full, torch.minimum(d_body, d_tool))


def test_one_occupied_cell_is_seen_at_the_radii_that_reach_it() -> None:
    m = _model()
    assert m.self_distance is not None
    proprio = torch.randn(1, m.proprio_dim) * 0.5
    d_body, d_tool = m.self_distance.parts(proprio)
    for j in (int(torch.argmin(d_tool[0])), int(torch.argmin(d_body[0])), 0):
        logits = torch.full((1, *m.grid_shape), -20.0)
        logits.view(1, -1)[0, j] = 20.0
        f = m.proximity_features(logits, d_body, d_tool)[0]
        for k, r in enumerate((0.05, 0.15)):
            assert bool(f[k] > 0.99) == bool(d_body[0, j] < r)
            assert bool(f[2 + k] > 0.99) == bool(d_tool[0, j] < r)


def test_config_without_the_field_loads_with_it_off() -> None:
    d = PerceptionConfig().to_dict()
    del d["critic_proximity"]
    assert PerceptionConfig.from_dict(d).critic_proximity is False
    assert PerceptionConfig.from_dict(PerceptionConfig().to_dict()).critic_proximity is True


def test_warm_start_from_a_bundle_without_proximity_computes_the_same_critic() -> None:
    from toolaware_core.perception.train import warm_start

    wc = load_workcell(DEFAULT_WORKCELL_PATH)
    torch.manual_seed(3)
    old = PerceptionModel.from_workcell(wc, PerceptionConfig(critic_proximity=False)).eval()
    new = PerceptionModel.from_workcell(wc, PerceptionConfig()).eval()
    assert warm_start(new, old) == len(old.state_dict())
    g = old.grid_shape
    vox = (torch.rand(2, *g) < 0.1).float()
    mem = torch.rand(2, *g)
    pro = torch.randn(2, old.proprio_dim) * 0.3
    a, b = old(vox, mem, pro), new(vox, mem, pro)
    torch.testing.assert_close(a.v_body_logit, b.v_body_logit)
    torch.testing.assert_close(a.v_tool_logit, b.v_tool_logit)
    torch.testing.assert_close(a.occ_logits, b.occ_logits)


def test_measured_features_match_brute_force() -> None:
    """Per radius r: 1 if any input voxel off the fixtures lies farther than measured_inner_m from both
    body and tool box and closer than r to the body (tool box), else 0."""
    m = _model()
    assert m.self_distance is not None and m.measured
    n, g = 3, m.grid_shape
    gen = torch.Generator().manual_seed(2)
    vox = (torch.rand(n, *g, generator=gen) < 0.02).float()
    proprio = torch.randn(n, m.proprio_dim, generator=gen) * 0.5
    d_body, d_tool = m.self_distance.parts(proprio)
    got = m.measured_features(vox, d_body, d_tool).numpy()
    x = vox.reshape(n, -1).numpy() * m.measured_mask.numpy()
    db, dt = d_body.numpy(), d_tool.numpy()
    dm = np.minimum(db, dt)
    inner, radii = m.config.measured_inner_m, m.config.measured_radii_m
    want = np.zeros((n, 2 * len(radii)))
    for i in range(n):
        for k, r in enumerate(radii):
            for j in range(x.shape[1]):
                if x[i, j] > 0 and dm[i, j] > inner and db[i, j] < r:
                    want[i, k] = 1.0
                if x[i, j] > 0 and dm[i, j] > inner and dt[i, j] < r:
                    want[i, len(radii) + k] = 1.0
    np.testing.assert_array_equal(got, want)
    assert 0 < want.sum() < want.size  # the test sees both outcomes


def test_measured_features_ignore_the_robot_own_points() -> None:
    """Voxels of cells within measured_inner_m of the body (where the robot's own points fall) do not
    count; one voxel just outside does."""
    m = _model()
    assert m.self_distance is not None
    proprio = torch.randn(1, m.proprio_dim) * 0.5
    d_body, d_tool = m.self_distance.parts(proprio)
    inner = m.config.measured_inner_m
    near = (torch.minimum(d_body, d_tool)[0] <= inner).float()
    f = m.measured_features(near.reshape(1, *m.grid_shape), d_body, d_tool)
    assert float(f.sum()) == 0.0
    k = len(m.config.measured_radii_m) - 1  # the widest shell
    dm = torch.minimum(d_body, d_tool)[0]
    shell = (dm > inner) & (d_body[0] < m.config.measured_radii_m[k]) & (m.measured_mask > 0)
    j = int(torch.nonzero(shell)[0])
    one = torch.zeros(1, *m.grid_shape)
    one.view(1, -1)[0, j] = 1.0
    assert float(m.measured_features(one, d_body, d_tool)[0, k]) == 1.0


def test_config_without_measured_loads_with_it_off_and_warm_start_keeps_the_critic() -> None:
    from toolaware_core.perception.train import warm_start

    d = PerceptionConfig().to_dict()
    del d["critic_measured"]
    assert PerceptionConfig.from_dict(d).critic_measured is False
    wc = load_workcell(DEFAULT_WORKCELL_PATH)
    torch.manual_seed(4)
    old = PerceptionModel.from_workcell(wc, PerceptionConfig(critic_measured=False)).eval()
    new = PerceptionModel.from_workcell(wc, PerceptionConfig()).eval()
    assert new.measured and not old.measured
    assert warm_start(new, old) == len(old.state_dict())
    g = old.grid_shape
    vox = (torch.rand(2, *g) < 0.1).float()
    mem, pro = torch.rand(2, *g), torch.randn(2, old.proprio_dim) * 0.3
    torch.testing.assert_close(old(vox, mem, pro).v_body_logit, new(vox, mem, pro).v_body_logit)
    torch.testing.assert_close(old(vox, mem, pro).v_tool_logit, new(vox, mem, pro).v_tool_logit)


def test_fixture_cells_are_left_out_of_the_measured_features() -> None:
    """The default cell's table top is the workspace floor: its bottom voxel layer (centres 2.5 cm above
    the table) is masked, the layers above are not; a cell without fixtures masks nothing."""
    from dataclasses import replace

    from toolaware_core.perception.model import fixture_free_cells

    wc = load_workcell(DEFAULT_WORKCELL_PATH)
    mask = fixture_free_cells(wc)
    assert mask.shape == wc.workspace.grid_shape
    assert float(mask[:, :, 0].max()) == 0.0 and float(mask[:, :, 1:].min()) == 1.0
    assert float(fixture_free_cells(replace(wc, fixtures=())).min()) == 1.0
    m = _model()
    torch.testing.assert_close(m.measured_mask, mask.reshape(-1))
