"""WorkcellEditor and History: accepted edits, refusals, undo/redo, save/load without silent overwrite."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from app.studio.editor import WorkcellEditor, set_path
from app.studio.history import History
from toolaware_core.errors import WorkcellError
from toolaware_core.workcell import Workcell, load_workcell


def test_history_linear_undo_redo_and_limit() -> None:
    h = History(0, limit=3)
    for v in (1, 2, 3, 4):
        h.push(v)
    assert h.present == 4
    assert [h.undo() for _ in range(4)] == [True, True, True, False]  # only 3 past states kept
    assert h.present == 1
    assert h.redo() and h.present == 2
    h.push(9)  # a new edit drops the redo branch
    assert not h.can_redo and h.present == 9


def test_set_path_nested_and_errors() -> None:
    data = {"a": {"b": [1, {"c": 2}]}}
    set_path(data, "a.b[1].c", 5)
    assert data == {"a": {"b": [1, {"c": 5}]}}
    with pytest.raises(WorkcellError):
        set_path(data, "a.x", 1)
    with pytest.raises(WorkcellError):
        set_path(data, "a.b[7]", 1)


def test_edit_accepted_changes_grid(tiny_workcell: Workcell) -> None:
    ed = WorkcellEditor(tiny_workcell)
    seen: list[tuple[int, int, int]] = []
    ed.on_change(lambda old, new: seen.append(new.grid_shape))
    res = ed.set("workspace.resolution", 0.05)
    assert res.ok
    # 0.6 x 1.0 x 0.6 m at 0.05 m: 12 x 20 x 12 (hand-computed)
    assert ed.workcell.grid_shape == (12, 20, 12) and seen == [(12, 20, 12)]
    assert ed.can_undo and ed.revision == 1


def test_invalid_edit_refused_and_last_valid_stays(tiny_workcell: Workcell) -> None:
    ed = WorkcellEditor(tiny_workcell)
    res = ed.set("workspace.resolution", 0.07)  # 0.6 / 0.07 is not whole
    assert not res.ok and res.field == "workspace.resolution" and "nearest valid" in res.message
    assert ed.workcell == tiny_workcell and not ed.can_undo and ed.revision == 0
    # a cross-field check: a camera looking away from the workspace
    res = ed.set("cameras[0].pose.xyz", (0.5, 5.0, 0.65))
    assert not res.ok and res.field == "cameras[0].pose"
    assert ed.workcell == tiny_workcell
    # set_many is all or nothing
    res = ed.set_many({"workspace.size": (0.8, 1.0, 0.6), "workspace.resolution": -1.0})
    assert not res.ok and ed.workcell.workspace.size == tiny_workcell.workspace.size


def test_undo_redo_round_trip(tiny_workcell: Workcell) -> None:
    ed = WorkcellEditor(tiny_workcell)
    assert ed.set("tool.default.size", (0.05, 0.05, 0.1)).ok
    assert ed.set("limits.ee_speed", 0.3).ok
    edited = ed.workcell
    assert ed.undo() and ed.workcell.limits.ee_speed == tiny_workcell.limits.ee_speed
    assert ed.undo() and ed.workcell == tiny_workcell
    assert not ed.undo()
    assert ed.redo() and ed.redo() and ed.workcell == edited
    assert not ed.redo()


def test_apply_validates_replace(tiny_workcell: Workcell) -> None:
    ed = WorkcellEditor(tiny_workcell)
    res = ed.apply(lambda w: dataclasses.replace(w, name=""))
    assert not res.ok and res.field == "name" and ed.workcell == tiny_workcell


def test_save_never_overwrites_silently(tiny_workcell: Workcell, tmp_path: Path) -> None:
    ed = WorkcellEditor(tiny_workcell)
    p = tmp_path / "cell.yaml"
    ed.save(p)
    assert load_workcell(p) == tiny_workcell
    assert ed.set("limits.ee_speed", 0.25).ok
    with pytest.raises(WorkcellError):
        ed.save(p)
    assert load_workcell(p).limits.ee_speed == tiny_workcell.limits.ee_speed  # file unchanged
    ed.save(p, overwrite=True)
    assert load_workcell(p).limits.ee_speed == 0.25


def test_load_bad_file_refused(tiny_workcell: Workcell, tmp_path: Path) -> None:
    ed = WorkcellEditor(tiny_workcell)
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nrobot: {model: indy7}\n")
    res = ed.load(bad)
    assert not res.ok and ed.workcell == tiny_workcell
    good = tmp_path / "good.yaml"
    ed.save(good)
    assert ed.set("limits.ee_speed", 0.2).ok
    assert ed.load(good).ok and ed.workcell.limits.ee_speed == tiny_workcell.limits.ee_speed
    assert ed.undo() and ed.workcell.limits.ee_speed == 0.2  # loading is undoable
