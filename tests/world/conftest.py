"""Small worlds for the world tests (tiny grid and camera, a small target pool)."""

from __future__ import annotations

import pytest
import torch

from toolaware_core.workcell import Workcell
from toolaware_core.world import BatchedWorld, WorldConfig

SMALL = WorldConfig(target_pool=64)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture()
def tiny_world(tiny_workcell: Workcell) -> BatchedWorld:
    return BatchedWorld(tiny_workcell, 4, seed=0, config=SMALL)
