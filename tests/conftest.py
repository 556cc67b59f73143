"""Shared fixtures: the default workcell and its robot, a tiny workcell for fast tests."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from toolaware_core.robot import RobotModel, load_robot
from toolaware_core.workcell import Workcell, load_workcell
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH, WORKCELLS_DIR

ALL_WORKCELLS = sorted(WORKCELLS_DIR.glob("*.yaml"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs CUDA")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def workcell() -> Workcell:
    return load_workcell(DEFAULT_WORKCELL_PATH)


@pytest.fixture(scope="session")
def tiny_workcell(workcell: Workcell) -> Workcell:
    """The default cell at a coarse 0.1 m grid (6 x 10 x 6) and a small camera image."""
    ws = dataclasses.replace(workcell.workspace, resolution=0.1)
    cams = tuple(dataclasses.replace(c, resolution=(64, 48)) for c in workcell.cameras)
    return dataclasses.replace(workcell, workspace=ws, cameras=cams)


@pytest.fixture(scope="session")
def robot(workcell: Workcell) -> RobotModel:
    return load_robot(workcell)


@pytest.fixture(params=ALL_WORKCELLS, ids=[p.stem for p in ALL_WORKCELLS])
def any_workcell_path(request: pytest.FixtureRequest) -> Path:
    return request.param
