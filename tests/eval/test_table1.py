"""Table I bookkeeping (hand-made rows) and one real lock-step trial through the runner."""

from __future__ import annotations

from toolaware_core.eval.table1 import Table1Config, TrialRow, controller_name, run_table1, summarize


def _row(method: str, cond: str, outcome: str) -> TrialRow:
    return TrialRow(method, cond, 0, outcome, 10, 0.2, 0.1, 0.0, 1.0, 0.1)


def test_rates_are_percent_of_trials() -> None:
    rows = [
        _row("gt+apf", "static", "success"),
        _row("gt+apf", "static", "success"),
        _row("gt+apf", "static", "collision"),
        _row("gt+apf", "static", "timeout"),
        _row("gt+apf", "0.2", "collision"),
        _row("gt+apf", "0.2", "success"),
        _row("gt+apf", "0.4", "collision"),
        _row("gt+apf", "0.4", "collision"),
        _row("ours", "static", "success"),
    ]
    t = summarize(rows)
    assert t["gt+apf"]["static_success"] == 50.0 and t["gt+apf"]["static_collision"] == 25.0
    assert t["gt+apf"]["collision_0.2"] == 50.0 and t["gt+apf"]["collision_0.4"] == 100.0
    assert t["gt+apf"]["trials"] == 2  # the smallest count among the conditions run
    assert t["ours"]["static_success"] == 100.0 and "collision_0.2" not in t["ours"]
    assert list(t) == ["gt+apf", "ours"]


def test_controller_names() -> None:
    assert controller_name("hull+mppi") == "hull-mppi" and controller_name("ours") == "ours"


def test_one_real_trial(workcell, tmp_path) -> None:  # noqa: ANN001
    cfg = Table1Config(trials=1, methods=("gt+apf",), conditions=("static",), camera_decimation=8,
                       record_dir=str(tmp_path))  # fmt: skip
    table, rows = run_table1(workcell, cfg)
    assert len(rows) == 1 and rows[0].outcome in ("success", "collision", "timeout")
    assert table["gt+apf"]["trials"] == 1
    assert (tmp_path / "gt_apf_static.npz").is_file()
