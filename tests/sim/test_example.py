"""The example script drives the controller without the app (a few ticks, in-process)."""

from __future__ import annotations

import runpy
import sys

import pytest

from toolaware_core.workcell.summary import REPO_ROOT


def test_drive_controller_example(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(sys, "argv", ["drive_controller.py", "--ticks", "6"])
    runpy.run_path(str(REPO_ROOT / "examples" / "drive_controller.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert "branch=" in out and "final flange-to-target distance" in out
