"""``toolaware bench paper`` end to end on a tiny budget, and its argument errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from toolaware_core.eval.paper_bench import PaperBenchConfig, run_paper_bench
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH, REPO_ROOT


def test_one_trial_writes_json_and_report(workcell, tmp_path: Path) -> None:  # noqa: ANN001
    cfg = PaperBenchConfig(trials=1, methods=("gt+apf",), conditions=("static",), grid=False, compute=False,
                           camera_decimation=8)  # fmt: skip
    res = run_paper_bench(workcell, DEFAULT_WORKCELL_PATH, tmp_path, cfg)
    data = json.loads((tmp_path / "paper_bench.json").read_text())
    entry = data["table1"]["gt+apf"]
    assert entry["trials"] == 1 and 0.0 <= entry["static_success"] <= 100.0
    assert res["table2"]["available"] is False
    assert "| GT pose | APF |" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "trajectories_static.png").is_file()


def test_unknown_method_is_a_clear_error() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "app", "bench", "paper", "--methods", "gt+foo", "--out", "/tmp/unused"],
        cwd=REPO_ROOT, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert p.returncode != 0
    assert "--methods" in p.stderr and "gt+apf" in p.stderr
