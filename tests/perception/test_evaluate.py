"""The held-out evaluation's near-arm metrics against a brute-force replay of the same closed loop."""

import math

import numpy as np
import pytest
import torch

from toolaware_core.perception.config import PerceptionConfig
from toolaware_core.perception.evaluate import NEAR_ARM_RADII_M, evaluate_model
from toolaware_core.perception.model import PerceptionModel
from toolaware_core.perception.self_geometry import SelfDistance
from toolaware_core.world import BatchedWorld, WorldConfig


def _make(wc, n, dev, seed):  # noqa: ANN001, ANN202
    return BatchedWorld(wc, n, dev, seed=seed, config=WorldConfig(target_pool=16))


def test_near_arm_recall_and_precision_match_a_replay(tiny_workcell):
    """Replay the world (same seed, nominal controller) and the model's closed loop (its prediction is
    the next memory, zeroed at an episode's end); per tick, env and cell, count the label's occupied
    cells and the predicted ones whose centre lies within r of the capsules or the tool box."""
    torch.manual_seed(11)
    model = PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(memory_hold=False)).eval()
    with torch.no_grad():  # predictions on both sides of 0.5
        model.cell2.bias.fill_(0.0)  # type: ignore[union-attr]
    T, N = 10, 3
    got = evaluate_model(model, tiny_workcell, N, T, seed=77, world_factory=_make, measure_speed=False)
    sd = SelfDistance.from_workcell(tiny_workcell)
    w = _make(tiny_workcell, N, "cpu", 77)
    obs = w.reset()
    lab = w.labels
    mem = torch.zeros_like(obs.voxels)
    R = len(NEAR_ARM_RADII_M)
    tp, ny, npred = np.zeros(R), np.zeros(R), np.zeros(R)
    with torch.no_grad():
        for _ in range(T):
            prob = model(obs.voxels, mem, obs.proprio).occupancy()
            pred = (prob > 0.5).reshape(N, -1).tolist()
            y = lab.occupancy.bool().reshape(N, -1).tolist()
            d = sd(obs.proprio).reshape(N, -1).tolist()
            for n in range(N):
                for j in range(len(y[n])):
                    for i, r in enumerate(NEAR_ARM_RADII_M):
                        if d[n][j] < r:
                            tp[i] += pred[n][j] and y[n][j]
                            ny[i] += y[n][j]
                            npred[i] += pred[n][j]
            out = w.step(w.nominal_action())
            mem = torch.where(out.dones.view(N, 1, 1, 1), 0.0, prob)
            obs, lab = out.obs, out.labels
    assert 0 < tp[-1] < min(ny[-1], npred[-1])  # neither side trivially 1
    for i, key in enumerate(("5.5cm", "10cm", "20cm")):
        recall, precision = got.metrics[f"near_arm_recall_{key}"], got.metrics[f"near_arm_precision_{key}"]
        want_r = tp[i] / ny[i] if ny[i] else math.nan
        want_p = tp[i] / npred[i] if npred[i] else math.nan
        assert recall == pytest.approx(want_r, nan_ok=True)
        assert precision == pytest.approx(want_p, nan_ok=True)
