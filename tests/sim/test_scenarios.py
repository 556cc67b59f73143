"""Scenarios: every one builds for every workcell, is deterministic per seed, and trials give outcomes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolaware_core.errors import ToolawareError
from toolaware_core.robot.chain import load_chain
from toolaware_core.sim.loop import run_trial
from toolaware_core.sim.scenarios import make_scenario, scenario_names
from toolaware_core.workcell import Workcell, load_workcell


@pytest.mark.parametrize("name", scenario_names())
def test_scenarios_build_deterministically(any_workcell_path: Path, name: str) -> None:
    wc = load_workcell(any_workcell_path)
    a, b, c = make_scenario(name, wc, 3), make_scenario(name, wc, 3), make_scenario(name, wc, 4)
    assert [o.start for o in a.obstacles] == [o.start for o in b.obstacles]
    if a.obstacles:
        assert [o.start for o in a.obstacles] != [o.start for o in c.obstacles]
    chain = load_chain(wc)
    # the start configuration puts the flange on the first target (free: the target box centre)
    p0 = a.command(0.0, chain.link_pose(a.q0, chain.ee_frame)).T_base_target[:3, 3]
    if name == "free":
        p0 = (np.asarray(wc.targets.position_min) + np.asarray(wc.targets.position_max)) / 2
    np.testing.assert_allclose(chain.link_pose(a.q0, chain.ee_frame)[:3, 3], p0, atol=1e-5)


def test_sweep_speed_and_obstacle_speed(workcell: Workcell) -> None:
    sc = make_scenario("dynamic_0.4", workcell, 0)
    eye = np.eye(4)
    p0 = sc.command(0.0, eye).T_base_target[:3, 3]
    p1 = sc.command(1.0, eye).T_base_target[:3, 3]
    assert np.linalg.norm(p1 - p0) == pytest.approx(0.25, abs=1e-9)  # 0.25 m/s
    ob = sc.obstacles[0]
    assert np.linalg.norm(ob.position(1.0) - ob.position(0.0)) == pytest.approx(0.4, abs=1e-9)
    # it heads for the middle of the EE path (world frame = base frame here), against the EE motion
    end = ob.position(100.0)
    mid = (sc.command(0.0, eye).T_base_target[:3, 3] + sc.command(100.0, eye).T_base_target[:3, 3]) / 2
    np.testing.assert_allclose(end[:2], mid[:2], atol=1e-9)
    assert (ob.position(1.0) - ob.position(0.0))[1] < 0 < (p1 - p0)[1]


def test_unknown_scenario_lists_names(workcell: Workcell) -> None:
    with pytest.raises(ToolawareError, match="dynamic_0.2"):
        make_scenario("nope", workcell)


def test_ik_collides_with_the_static_obstacle_and_free_space_succeeds(workcell: Workcell) -> None:
    r = run_trial(workcell, "dynamic_static", "ik", seed=0, camera_decimation=16)
    assert r.collision and not r.success and r.outcome == "collision"
    assert r.min_clearance <= 0.0
    f = run_trial(workcell, "free", "ik", seed=0, camera_decimation=16)
    assert f.success and not f.collision
    assert f.final_pos_err < 1e-5  # 0.01 mm in MuJoCo physics


def test_detour_modes_differ_only_in_tool_contact(workcell: Workcell) -> None:
    """The low box is below the flange and above the tool tip: the IK sweep drags the tool over it.
    Engage mode allows that; Protective mode counts it as a collision."""
    e = run_trial(workcell, "detour_engage", "ik", seed=0, camera_decimation=16)
    p = run_trial(workcell, "detour_protective", "ik", seed=0, camera_decimation=16)
    assert p.collision
    assert not e.collision and e.success


def test_every_workcell_runs_the_tool_aware_controller_a_few_ticks(any_workcell_path: Path) -> None:
    wc = load_workcell(any_workcell_path)
    r = run_trial(wc, "dynamic_0.2", "ours", seed=1, max_steps=4, camera_decimation=16)
    assert r.steps == 4 and sum(r.branch_counts.values()) == 4
    assert "inference_ms" in r.timing_p50_ms
