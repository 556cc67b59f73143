"""The world on CUDA agrees with the CPU on the same state (skipped without CUDA)."""

from __future__ import annotations

import pytest

from toolaware_core.workcell import Workcell
from toolaware_core.world.bench import device_agreement


@pytest.mark.gpu
def test_cuda_matches_cpu(tiny_workcell: Workcell) -> None:
    r = device_agreement(tiny_workcell, "cuda", envs=16)
    assert r["q_max_abs_diff"] < 1e-5 and r["esdf_max_abs_diff"] < 1e-5
    assert r["costs_equal_fraction"] > 0.99 and r["depth_hit_agreement"] > 0.999


def test_device_agreement_on_cpu_is_exact(tiny_workcell: Workcell) -> None:
    r = device_agreement(tiny_workcell, "cpu", envs=4)
    assert r["q_max_abs_diff"] == 0.0 and r["depth_hit_agreement"] == 1.0 and r["costs_equal_fraction"] == 1.0
