"""Every subcommand has --help; the core never imports the app; the workcell commands work."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from app.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def _all_command_paths() -> list[list[str]]:
    import argparse

    out: list[list[str]] = []

    def walk(p: argparse.ArgumentParser, words: list[str]) -> None:
        out.append(words)
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sub in a.choices.items():
                    walk(sub, [*words, name])

    walk(build_parser(), [])
    return out


@pytest.mark.parametrize("words", _all_command_paths(), ids=lambda w: " ".join(w) or "toolaware")
def test_help_on_every_subcommand(words: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main([*words, "--help"])
    assert e.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_core_never_imports_app() -> None:
    for path in (ROOT / "toolaware_core").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for n in names:
                assert n.split(".")[0] != "app", f"{path} imports {n}"


def test_workcell_validate_and_show(any_workcell_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["workcell", "validate", str(any_workcell_path)]) == 0
    assert main(["workcell", "show", str(any_workcell_path)]) == 0
    assert "grid" in capsys.readouterr().out


def test_workcell_validate_reports_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    text = (
        (ROOT / "workcells" / "indy7_paper.yaml").read_text().replace("resolution: 0.05", "resolution: 0.07")
    )
    bad.write_text(text)
    assert main(["workcell", "validate", str(bad)]) == 2
    assert "workspace.resolution" in capsys.readouterr().err


def test_bench_kinematics_prints_json() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "app", "bench", "kinematics", "--json", "--ik-targets", "20"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    ).stdout
    data = json.loads(out)
    for key in (
        "fk_batch_configs_per_s",
        "fk_max_abs_diff_vs_pinocchio_m",
        "ik_median_ms",
        "ik_p99_ms",
        "ik_max_pos_err_m",
        "ik_max_rot_err_deg",
        "device",
    ):
        assert key in data
    assert data["fk_max_abs_diff_vs_pinocchio_m"] <= 1e-6


def test_demo_runs() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "app", "demo", "--scenario", "free", "--max-steps", "20"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    ).stdout
    lines = out.splitlines()
    assert any(line.startswith("free ") for line in lines) and "branches" in out
