"""The Train panel over the real job manager, with its bounded ``selftest`` job kind (a child process
that prints PROGRESS lines): refusal for unsaved edits, progress, curves, summary, cancel."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from app.studio.editor import WorkcellEditor
from app.studio.train_panel import TrainPanel, bundle_of, format_eta
from tests.app.test_studio_support import viser_server_fixture  # noqa: F401
from toolaware_core.jobs.manager import JobManager
from toolaware_core.jobs.store import JobRecord
from toolaware_core.workcell import Workcell


def _wait(cond, timeout: float = 30.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return False


def _mgr(panel: TrainPanel) -> JobManager:
    assert panel.manager is not None
    return panel.manager


@pytest.fixture
def train(viser_server: viser.ViserServer, tiny_workcell: Workcell, tmp_path: Path) -> Iterator[TrainPanel]:
    wdir = tmp_path / "workcells"
    wdir.mkdir()
    editor = WorkcellEditor(tiny_workcell)
    tab = viser_server.gui.add_tab_group().add_tab("Train")
    panel = TrainPanel(
        viser_server,
        tab,
        editor,
        runs_dir=tmp_path / "runs",
        workcells_dir=wdir,
        kind="selftest",
        params={"steps": 6, "step_seconds": 0.05},
    )
    yield panel
    panel.close()


def test_unsaved_workcell_is_refused(train: TrainPanel) -> None:
    assert train.train() is None
    assert "unsaved" in train.job_md.content


def test_train_job_progress_curves_and_summary(train: TrainPanel) -> None:
    train.editor.save(train.workcells_dir / "cell.yaml")
    rec = train.train()
    assert rec is not None and rec.workcell == "cell"
    assert _wait(lambda: _mgr(train).get(rec.id).status == "succeeded")
    assert _wait(lambda: "succeeded" in train.job_md.content)
    assert train.progress.value == 100.0
    # selftest reports metrics step and sum: both plotted, one point per progress update
    t, *curves = train.curves.data
    assert len(curves) == 2 and len(t) >= 2 and curves[0][-1] == 6
    assert t[-1] == 100.0 and np.all(np.diff(t) >= 0)  # x = progress [%]
    assert "Evaluation summary" in train.summary_md.content and "result.json" in train.summary_md.content
    assert train.use_new_btn.disabled  # selftest declares no model bundle
    train.editor.set("limits.ee_speed", 0.2)
    assert train.train() is None  # unsaved again


def test_cancel(train: TrainPanel) -> None:
    train.extra_params = {"steps": 1000, "step_seconds": 0.05}
    train.editor.save(train.workcells_dir / "cell.yaml")
    rec = train.train()
    assert rec is not None
    assert _wait(lambda: _mgr(train).get(rec.id).status == "running")
    train.cancel_btn.value = True  # type: ignore[misc]
    assert _wait(lambda: _mgr(train).get(rec.id).status == "cancelled")
    assert _wait(lambda: "cancelled" in train.job_md.content)


def test_helpers() -> None:
    assert format_eta(None) == "time left: —"
    assert format_eta(65.2) == "time left: 1 min 05 s"
    assert format_eta(9.6) == "time left: 10 s"
    rec = JobRecord(
        "x", "train", "c", {}, [], "succeeded", 0.0, artifacts=[{"path": "bundle.pt", "kind": "bundle"}]
    )
    assert bundle_of(rec) == "bundle.pt"


def test_second_manager_on_same_runs_is_reported(train: TrainPanel, viser_server: viser.ViserServer) -> None:
    other = TrainPanel(
        viser_server,
        viser_server.gui.add_tab_group().add_tab("Train 2"),
        train.editor,
        runs_dir=_mgr(train).runs_root,
        workcells_dir=train.workcells_dir,
    )
    assert other.manager is None and other.train_btn.disabled
    assert "Training unavailable" in other.job_md.content and other.train() is None
    other.close()


def test_earlier_models_include_runs_bundles(train: TrainPanel) -> None:
    run = _mgr(train).runs_root / "20260101-000000-abcdef"
    run.mkdir()
    (run / "bundle.pt").write_bytes(b"not loaded here")
    used: list[Path] = []
    train.on_use_model = used.append
    train.refresh_models()
    assert train.models.options == ("20260101-000000-abcdef (runs/)",)
    assert not train.use_old_btn.disabled
    train.use_old_btn.value = True  # type: ignore[misc]
    assert used == [run / "bundle.pt"]
