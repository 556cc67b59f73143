"""Shared fixtures and test doubles of the studio tests (no tests here; imported by test_studio_*).

A viser server on a free loopback port (no browser), a Configure panel on the tiny workcell, and
``FakeLiveSim``: a stand-in of ``toolaware_core.sim.LiveSim`` following docs/runtime.md, for the
handle-level tests of the Live panel (the end-to-end test uses the real runtime)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import viser

from app.studio.configure_panel import ConfigurePanel
from app.studio.editor import WorkcellEditor
from app.studio.scene import WorkcellScene
from app.studio.util import free_port
from toolaware_core.workcell import Workcell


@pytest.fixture(name="viser_server")
def viser_server_fixture() -> Iterator[viser.ViserServer]:
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(name="configure")
def configure_fixture(
    viser_server: viser.ViserServer, tiny_workcell: Workcell, tmp_path: Path
) -> ConfigurePanel:
    editor = WorkcellEditor(tiny_workcell)
    scene = WorkcellScene(viser_server)
    tab = viser_server.gui.add_tab_group().add_tab("Configure")
    return ConfigurePanel(viser_server, tab, editor, scene, workcells_dir=tmp_path)


class FakeLiveSim:
    """Follows the LiveSim contract of docs/runtime.md closely enough for the panel: ``step`` makes
    one tick synchronously and calls the subscribers; setters record what they were given."""

    def __init__(self, wc: Workcell, scenario: str, bundle: Path | None) -> None:
        self.wc, self.scenario, self.bundle = wc, scenario, bundle
        self.tick = 0
        self.mode: str = wc.control.mode
        self.tool: object = None
        self.obstacles: object = ()
        self.targets: list[np.ndarray] = []
        self.started = False
        self.resets = 0
        self._subs: list[Callable[[Any], None]] = []
        self._snap: Any = None

    def subscribe(self, fn: Callable[[Any], None]) -> Callable[[], None]:
        self._subs.append(fn)
        return lambda: self._subs.remove(fn)

    def start(self) -> None:
        self.started = True

    def stop(self) -> None:
        self.started = False

    def reset(self, seed: int | None = None) -> None:
        self.resets += 1
        self.tick = 0

    def snapshot(self) -> Any:
        return self._snap

    def set_target(self, T_base_target: np.ndarray) -> None:
        self.targets.append(np.asarray(T_base_target))

    def set_mode(self, mode: str) -> None:
        self.mode = mode

    def set_tool(self, tool: object) -> None:
        self.tool = tool

    def set_scenario(self, name: str, seed: int = 0) -> None:
        self.scenario = name

    def set_scene_obstacles(self, obstacles: object) -> None:
        self.obstacles = obstacles

    def step(self, occupancy: np.ndarray | None = None) -> Any:
        """One tick: V_body = 0.1 * tick, V_tool = 0.05 * tick (known values for the test)."""
        self.tick += 1
        nx, ny, nz = self.wc.grid_shape
        occ = np.zeros((nx, ny, nz), np.float32) if occupancy is None else occupancy
        T = np.eye(4)
        T[:3, 3] = (0.5, 0.0, 0.4)
        self._snap = SimpleNamespace(
            t=self.tick * self.wc.dt, tick=self.tick, q=np.array(HOME), T_world_ee=T, T_base_target=T,
            v_body=0.1 * self.tick, v_tool=0.05 * self.tick, branch="rl", hold=False, fault=None,
            mode=self.mode, timings={"total_ms": 7.5}, points=np.zeros((5, 3), np.float32),
            occupancy=occ, min_distance=0.3, scenario=self.scenario, phase="run", outcome="running",
        )  # fmt: skip
        for fn in list(self._subs):
            fn(self._snap)
        return self._snap


HOME = (0.0, 0.0, -1.5708, 0.0, -1.5708, 0.0)
