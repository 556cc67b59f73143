"""Report layout and plots from a hand-made result."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolaware_core.eval.report import table1_markdown, table2_markdown, write_report
from toolaware_core.eval.tracking_grid import GridConfig, grid_targets


def test_table1_markdown_rows_and_paper_numbers() -> None:
    md = table1_markdown({"gt+apf": {"static_success": 80.0, "static_collision": 20.0, "collision_0.2": 40.0,
                                     "collision_0.4": 60.0, "trials": 5}})  # fmt: skip
    assert "| GT pose | APF | 80 (100) | 20 (0) | 40 (2) | 60 (18) | 5 |" in md


def test_table2_markdown_marks_the_teacher_as_a_reference() -> None:
    row = {"protective_success": 51.25, "protective_collision": 1.5, "protective_tool": 1.5,
           "engage_success": 61.4, "engage_collision": 1.25, "trained": True, "privileged": True}  # fmt: skip
    md = table2_markdown({"available": True, "rows": {"teacher": row}})
    assert "| Teacher (ground truth; reference, not a method) | 51.25 (-) | 1.50 (-) |" in md


def test_report_with_grid_and_trajectories(tmp_path: Path) -> None:
    trials = tmp_path / "trials"
    trials.mkdir()
    t = np.linspace(0, 1, 20)
    np.savez(trials / "ours_static.npz", t=t, p_world_ee=np.column_stack([t, t, t]), collision=np.zeros(20, bool),
             v_body=t, v_tool=t / 2)  # fmt: skip
    result = {
        "table1": {"ours": {"static_success": 100.0, "static_collision": 0.0, "trials": 1}},
        "table2": {"available": False, "reason": "skipped"},
        "tracking_grid": {
            "x": 0.5,
            "y": [0.0, 0.1],
            "z": [0.1],
            "errors": {"ours": [[0.001, None]]},
            "summary": {"ours": {"median_mm": 1.0, "max_mm": 1.0, "points": 1}},
        },  # fmt: skip
        "compute": {"protocol": "test", "methods": {}},
    }
    md = write_report(result, tmp_path).read_text()
    for name in ("trajectories_static.png", "critic_traces.png", "grid_ours.png"):
        assert (tmp_path / name).is_file() and name in md
    assert "Not measured: skipped" in md


def test_grid_targets_cover_the_target_box(workcell) -> None:  # noqa: ANN001
    ys, zs = grid_targets(workcell, GridConfig())
    assert np.allclose(np.diff(ys), 0.1) and np.allclose(np.diff(zs), 0.1)
    assert (
        ys.min() >= workcell.targets.position_min[1] - 1e-9
        and zs.max() <= workcell.targets.position_max[2] + 1e-9
    )


def test_compact_report_draws_three_pngs_from_the_json_traces(tmp_path: Path) -> None:
    t = np.linspace(0, 1, 5).tolist()
    trace = {"t": t, "p_world_ee": [[x, x, x] for x in t], "v_body": t, "v_tool": t, "collision_tick": None,
             "p_collision": None}  # fmt: skip
    result = {
        "table1": {"ours": {"static_success": 0.0, "static_collision": 0.0, "trials": 1}},
        "table1_first_trials": {
            "ours_static": trace,
            "gt+apf_static": {**trace, "p_collision": [0.5, 0.5, 0.5]},
        },
        "tracking_grid": {
            "x": 0.5,
            "y": [0.0, 0.1],
            "z": [0.1],
            "errors": {"ours": [[0.001, None]], "mppi": [[None, 0.002]]},
            "summary": {},
        },  # fmt: skip
    }
    write_report(result, tmp_path, compact=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "critic_traces.png", "grid.png", "report.md", "trajectories.png"
    ]  # fmt: skip
