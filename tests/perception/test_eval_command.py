"""``toolaware eval perception``: the goal's keys in its JSON, a progress bar on stderr, bad input refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.cli import main
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

KEYS = (
    "iou_visible",
    "iou_occluded_seen",
    "robot_tool_false_positive_rate",
    "critic_auroc_body",
    "critic_auroc_tool",
    "inference_ms_cpu_batch1",
    "episodes",
)


def test_prints_the_goal_keys_with_a_progress_bar(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["eval", "perception", "--workcell", str(DEFAULT_WORKCELL_PATH), "--envs", "2", "--steps", "3"]
    assert main([*base, "--plot", str(tmp_path / "cal.png"), "--json"]) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert all(k in res for k in KEYS) and res["episodes"] >= 2
    assert res["inference_ms_cpu_batch1"] > 0 and (tmp_path / "cal.png").is_file()
    assert "eval perception" in cap.err  # the tqdm bar of the ticks
    assert main([*base, "--plot", str(tmp_path / "cal2.png"), "--quiet"]) == 0
    assert "eval perception" not in capsys.readouterr().err
    assert main([*base[:4], "--envs", "0"]) == 2
    assert "--envs" in capsys.readouterr().err


def test_sweeping_held_out_targets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--sweep-fraction``: the held-out targets sweep (said in the JSON); out of range or with
    ``--update-bundle`` it is refused with the field named."""
    base = ["eval", "perception", "--workcell", str(DEFAULT_WORKCELL_PATH), "--envs", "2", "--steps", "3"]
    assert main([*base, "--plot", str(tmp_path / "cal.png"), "--sweep-fraction", "1", "--quiet"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["sweep_fraction"] == 1.0 and all(k in res for k in KEYS)
    assert main([*base, "--sweep-fraction", "1.5", "--quiet"]) == 2
    assert "sweep_fraction" in capsys.readouterr().err
    assert main([*base, "--sweep-fraction", "0.5", "--update-bundle", "--quiet"]) == 2
    assert "--update-bundle" in capsys.readouterr().err
