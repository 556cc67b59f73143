"""The critic's obstacle-motion features and the cell history they read (perception/motion.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from toolaware_core.perception.config import PerceptionConfig, PerceptionConfigError
from toolaware_core.perception.data import NominalRollouts
from toolaware_core.perception.model import PerceptionModel
from toolaware_core.perception.motion import MOTION_FEATURES, NO_FRAME, CellHistory, perceive
from toolaware_core.perception.train import warm_start
from toolaware_core.world import BatchedWorld, WorldConfig

from .test_batch1 import _proprio, _randomize, load_chain_cached


def _brute_force(
    model: PerceptionModel, occ: torch.Tensor, lag: torch.Tensor, pr: torch.Tensor
) -> np.ndarray:
    """The features by a loop over envs and cells (the documented definition, nothing vectorized)."""
    cfg = model.config
    assert model.self_distance is not None
    d_body, d_tool = (x.numpy() for x in model.self_distance.parts(pr))
    free = model.measured_mask.reshape(-1).numpy() > 0
    nq = model.self_distance.nq
    out = np.zeros((occ.shape[0], MOTION_FEATURES))
    for n in range(occ.shape[0]):
        no_old = lag[n, 0].item() < 0
        best = {("b", "now"): cfg.motion_clip_m, ("b", "lag"): cfg.motion_clip_m}
        best.update({("t", "now"): cfg.motion_clip_m, ("t", "lag"): cfg.motion_clip_m})
        for j in range(occ.shape[1]):
            if min(d_body[n, j], d_tool[n, j]) <= cfg.measured_inner_m or not free[j]:
                continue  # inside the measured shell (the robot's own points) or on a fixture
            now = occ[n, j].item() > 0
            old = now if no_old else lag[n, j].item() > 0.5
            old = old and free[j]
            for part, d in (("b", d_body[n, j]), ("t", d_tool[n, j])):
                if now:
                    best[(part, "now")] = min(best[(part, "now")], d)
                if old:
                    best[(part, "lag")] = min(best[(part, "lag")], d)
        keys = [("b", "now"), ("b", "lag"), ("t", "now"), ("t", "lag")]
        out[n, :4] = [min(best[k], cfg.motion_clip_m) / cfg.motion_clip_m for k in keys]
        q = pr[n].numpy()
        out[n, 4] = np.linalg.norm(q[:nq] - q[nq : 2 * nq]) * cfg.motion_lag_ticks
    return out


def test_motion_features_match_a_loop_over_cells(workcell) -> None:  # noqa: ANN001
    m = PerceptionModel.from_workcell(workcell, PerceptionConfig(critic_motion=True)).eval()
    rng = np.random.default_rng(4)
    chain = load_chain_cached(m)
    pr = torch.cat([_proprio(chain, rng) for _ in range(4)])
    M = math.prod(m.grid_shape)
    occ = torch.as_tensor(rng.normal(-1.5, 1.0, (4, M)), dtype=torch.float32)  # ~7 % of cells occupied
    lag = torch.as_tensor(rng.random((4, M)) < 0.07, dtype=torch.float32)
    lag[2] = NO_FRAME
    assert m.self_distance is not None
    db, dt = m.self_distance.parts(pr)
    got = m.motion_features(occ.reshape(4, *m.grid_shape), lag, pr, db, dt).numpy()
    want = _brute_force(m, occ, lag, pr)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert np.all(got[:, :4] < 1.0)  # every env has a cell within the clip: the test sees distances
    np.testing.assert_array_equal(got[2, [1, 3]], got[2, [0, 2]])  # no old frame: lagged = now
    assert np.any(got[[0, 1, 3]][:, 1] != got[[0, 1, 3]][:, 0])


def test_cell_history_gives_the_cells_of_lag_ticks_ago_and_forgets_on_reset() -> None:
    h = CellHistory(num_envs=2, num_cells=5, lag=3)
    frames = [torch.zeros(2, 5, dtype=torch.bool) for _ in range(7)]
    for t, f in enumerate(frames):
        f[:, t % 5] = True  # frame t marks cell t mod 5
    for t, f in enumerate(frames):
        lagged = h.lagged()
        if t < 3:
            assert torch.all(lagged == NO_FRAME)
        else:
            want_env0 = frames[t - 3][0].float()
            torch.testing.assert_close(lagged[0], want_env0)
        if t == 4:  # env 1 starts a new episode after this tick's push
            assert torch.all(lagged[1] >= 0)
        if t in (5, 6):
            assert torch.all(lagged[1] == NO_FRAME)  # its new episode is younger than the lag
        h.push(f)
        if t == 4:
            h.reset(torch.tensor([False, True]))
    with pytest.raises(ValueError, match="lag"):
        CellHistory(1, 5, lag=0)


def test_a_motion_model_warm_started_from_one_without_computes_the_same_values(tiny_workcell) -> None:  # noqa: ANN001
    src = _randomize(PerceptionModel.from_workcell(tiny_workcell), 5)
    m = PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(critic_motion=True)).eval()
    warm_start(m, src)
    rng = np.random.default_rng(2)
    chain = load_chain_cached(m)
    pr = torch.cat([_proprio(chain, rng) for _ in range(3)])
    x = torch.as_tensor(rng.random((3, *m.grid_shape)) < 0.2, dtype=torch.float32)
    lag = torch.as_tensor(rng.random((3, x[0].numel())) < 0.2, dtype=torch.float32)
    with torch.no_grad():
        a, b = src(x, x * 0.5, pr), m(x, x * 0.5, pr, lag)
    torch.testing.assert_close(b.v_body_logit, a.v_body_logit)
    torch.testing.assert_close(b.v_tool_logit, a.v_tool_logit)


def test_rollouts_feed_the_model_its_own_cells_of_lag_ticks_ago(tiny_workcell) -> None:  # noqa: ANN001
    cfg = PerceptionConfig(critic_motion=True, motion_lag_ticks=2)
    model = _randomize(PerceptionModel.from_workcell(tiny_workcell, cfg), 1)
    with torch.no_grad():
        model.cell2.bias.fill_(0.0)  # off the empty prior: some cells predicted occupied, some not
    world = BatchedWorld(tiny_workcell, 3, "cpu", seed=9, config=WorldConfig(target_pool=16))
    batch = NominalRollouts(world).collect(model, 6)
    assert batch.lagged is not None and batch.lagged.shape == (7, 3, math.prod(model.grid_shape))
    assert torch.all(batch.lagged[:2] == -1)  # fresh episodes: no frame that old yet
    cells = []
    with torch.no_grad():
        for t in range(6):
            lag = batch.lagged_at(torch.tensor([t] * 3), torch.arange(3))
            out = model(batch.voxels[t].float(), batch.memory[t].float(), batch.proprio[t], lag)
            cells.append(model.motion_cells(out.occ_logits))
    age = torch.zeros(3, dtype=torch.long)
    for t in range(7):
        for n in range(3):
            if age[n] >= 2:
                torch.testing.assert_close(batch.lagged[t, n].float(), cells[t - 2][n].float())
            else:
                assert torch.all(batch.lagged[t, n] == -1)
        if t < 6:
            age = torch.where(batch.done[t], 0, age + 1)
    assert cells[0].any() and not cells[0].all()


def test_perceive_runs_a_model_without_motion_features_plainly(tiny_workcell) -> None:  # noqa: ANN001
    calls = []

    def fake(vox, prev, pro):  # noqa: ANN001, ANN202 - a perception-like callable of three inputs
        calls.append(vox.shape)
        return "out"

    assert CellHistory.for_model(PerceptionModel.from_workcell(tiny_workcell), 2) is None
    assert perceive(fake, None, torch.zeros(1, 2), torch.zeros(1, 2), torch.zeros(1, 3)) == "out"
    assert calls == [(1, 2)]


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"critic_motion": True, "critic_measured": False}, "critic_motion"),
        ({"motion_lag_ticks": 0}, "motion_lag_ticks"),
        ({"motion_clip_m": 0.05}, "motion_clip_m"),
    ],
)
def test_motion_config_errors_name_the_field(kw: dict, field: str) -> None:
    with pytest.raises(PerceptionConfigError, match=field):
        PerceptionConfig(**kw)
