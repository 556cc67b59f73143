"""LiveSim: thread API, setters, subscriptions, recording, real-time pacing."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from toolaware_core.errors import ToolawareError
from toolaware_core.sim import LiveSim, LiveSimConfig, SimSnapshot
from toolaware_core.sim.recorder import BRANCH_CODES
from toolaware_core.workcell import ToolBox, Workcell


def _sim(wc: Workcell, **kw: object) -> LiveSim:
    cfg = dict(controller="ik", scenario="dynamic_0.2", camera_decimation=16)
    cfg.update(kw)
    return LiveSim(wc, LiveSimConfig(**cfg))  # type: ignore[arg-type]


def test_setters_take_effect_next_tick(workcell: Workcell) -> None:
    sim = _sim(workcell)
    s0 = sim.step(1)
    assert s0.mode == "protective" and s0.tick == 1
    sim.set_mode("engage")
    tb = ToolBox(size=(0.05, 0.05, 0.08), offset=(0.0, 0.0, 0.04))
    sim.set_tool(tb)
    T = s0.T_base_target.copy()
    T[2, 3] += 0.05
    sim.set_target(T)
    s1 = sim.step(1)
    assert s1.mode == "engage" and s1.tool_box == tb
    np.testing.assert_array_equal(s1.T_base_target, T)
    assert s1.occupancy is None  # the IK controller has no perception
    assert s1.points.ndim == 2 and s1.points.shape[1] == 3 and len(s1.points) > 0
    with pytest.raises(ToolawareError, match="engage"):
        sim.set_mode("careful")  # type: ignore[arg-type]
    with pytest.raises(ToolawareError, match="4, 4"):
        sim.set_target(np.eye(3))
    sim.set_scenario("pick_place", seed=2)
    s2 = sim.step(1)
    assert s2.scenario == "pick_place" and s2.tick == 1 and s2.phase == "approach_pick"


def test_thread_subscribe_stop_and_record(workcell: Workcell, tmp_path: Path) -> None:
    rec = tmp_path / "run.npz"
    sim = _sim(workcell, record_path=str(rec), max_ticks=25)
    got: list[int] = []
    names: list[str] = []

    def on_tick(s: SimSnapshot) -> None:
        got.append(s.tick)
        names.append(threading.current_thread().name)

    unsub = sim.subscribe(on_tick)
    sim.start()
    with pytest.raises(ToolawareError, match="running"):
        sim.step(1)
    deadline = time.time() + 30
    while sim.running and time.time() < deadline:
        time.sleep(0.01)
    path = sim.stop()
    assert sim.error is None
    assert got == list(range(1, 26)) and set(names) == {"toolaware-livesim"}
    unsub()
    sim.step(1)
    assert len(got) == 25  # unsubscribed
    assert path is not None
    d = np.load(path)
    assert d["q"].shape == (25, 6) and d["t"][0] == pytest.approx(workcell.dt)
    assert set(np.unique(d["branch"])) <= set(BRANCH_CODES.values())
    assert np.all(np.diff(d["t"]) > 0) and "timings_total_ms" in d


def test_realtime_mode_keeps_pace(tiny_workcell: Workcell) -> None:
    sim = _sim(tiny_workcell, realtime=True, max_ticks=15)
    t0 = time.perf_counter()
    sim.start()
    while sim.running:
        time.sleep(0.01)
    wall = time.perf_counter() - t0
    sim.stop()
    s = sim.snapshot()
    assert s is not None and s.tick == 15
    assert s.t == pytest.approx(15 * tiny_workcell.dt)
    assert wall >= 0.9 * s.t  # paced to the wall clock, not faster
