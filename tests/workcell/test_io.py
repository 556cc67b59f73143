"""Workcell YAML round trip, and one test per kind of bad input."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import yaml

from toolaware_core.errors import WorkcellError
from toolaware_core.robot import load_robot
from toolaware_core.workcell import (
    Workcell,
    dump_workcell,
    load_workcell,
    save_workcell,
    workcell_from_dict,
    workcell_hash,
    workcell_to_dict,
)
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH, summarize


@pytest.fixture()
def data() -> dict:
    return yaml.safe_load(DEFAULT_WORKCELL_PATH.read_text())


def test_every_workcell_loads_and_round_trips(any_workcell_path: Path, tmp_path: Path) -> None:
    wc = load_workcell(any_workcell_path)
    load_robot(wc)
    out = save_workcell(wc, tmp_path / "copy.yaml")
    again = load_workcell(out)
    assert again == wc
    assert workcell_to_dict(again) == workcell_to_dict(wc)
    assert dump_workcell(again) == dump_workcell(wc)
    assert "grid" in summarize(wc)


def test_default_is_the_paper_cell(workcell: Workcell) -> None:
    assert workcell.grid_shape == (12, 20, 12)
    assert workcell.workspace.size == (0.6, 1.0, 0.6)
    assert workcell.control.rate_hz == 50.0
    assert workcell.control.critic_threshold == 0.8
    assert workcell.limits.ee_speed == 0.5 and workcell.limits.joint_speed_fraction == 0.8


def _expect(data: dict, field: str) -> WorkcellError:
    with pytest.raises(WorkcellError) as e:
        workcell_from_dict(data, source_dir=DEFAULT_WORKCELL_PATH.parent)
    assert e.value.field == field, str(e.value)
    assert "allowed" in str(e.value)
    return e.value


def test_unknown_field(data: dict) -> None:
    data["workspace"]["resolutoin"] = 0.05
    err = _expect(data, "workspace.resolutoin")
    assert "did you mean 'resolution'" in str(err)


def test_missing_field(data: dict) -> None:
    del data["workspace"]
    _expect(data, "workspace")


def test_wrong_type(data: dict) -> None:
    data["workspace"]["resolution"] = "fine"
    err = _expect(data, "workspace.resolution")
    assert "a number" in str(err)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_or_infinity_anywhere(data: dict, bad: float) -> None:
    data["cameras"][0]["pose"]["xyz"][1] = bad
    err = _expect(data, "cameras[0].pose.xyz[1]")
    assert "finite" in str(err)


def test_negative_or_zero_size(data: dict) -> None:
    d = copy.deepcopy(data)
    d["workspace"]["size"][2] = 0.0
    _expect(d, "workspace.size")
    data["fixtures"][0]["size"][0] = -1.0
    _expect(data, "fixtures[0].size")


def test_resolution_must_divide_workspace(data: dict) -> None:
    data["workspace"]["resolution"] = 0.07
    err = _expect(data, "workspace.resolution")
    assert "nearest valid" in str(err) and "0.05" in str(err)


def test_inverted_joint_limits(data: dict) -> None:
    data["robot"]["limit_overrides"] = [{"joint": "joint1", "lower": 1.0, "upper": -1.0, "velocity": None}]
    _expect(data, "robot.limit_overrides[0].lower")


def test_override_inverted_against_urdf(data: dict) -> None:
    data["robot"]["limit_overrides"] = [{"joint": "joint1", "lower": 3.1}]
    wc = workcell_from_dict(data)
    with pytest.raises(WorkcellError) as e:
        load_robot(wc)
    assert e.value.field == "robot.limit_overrides[0]"


def test_camera_that_does_not_see_the_workspace(data: dict) -> None:
    data["cameras"][0]["pose"]["rpy"] = [0.0, 0.0, 0.0]  # looking straight down from beside the table
    err = _expect(data, "cameras[0].pose")
    assert "sees" in str(err)


def test_urdf_path_that_does_not_exist(data: dict) -> None:
    data["robot"]["model"] = "robots/nowhere.urdf"
    err = _expect(data, "robot.model")
    assert "nowhere.urdf" in str(err)


def test_unknown_robot_name(data: dict) -> None:
    data["robot"]["model"] = "indy8"
    err = _expect(data, "robot.model")
    assert "indy7" in str(err)


def test_inverted_range(data: dict) -> None:
    data["targets"]["position_min"][0] = 0.9
    _expect(data, "targets.position_min")


def test_save_refuses_silent_overwrite(workcell: Workcell, tmp_path: Path) -> None:
    p = save_workcell(workcell, tmp_path / "a.yaml")
    before = p.read_text()
    with pytest.raises(WorkcellError):
        save_workcell(workcell, p)
    assert p.read_text() == before
    save_workcell(workcell, p, overwrite=True)


def test_hash_ignores_runtime_inputs_only(workcell: Workcell) -> None:
    import dataclasses

    h = workcell_hash(workcell)
    renamed = dataclasses.replace(workcell, name="other name")
    assert workcell_hash(renamed) == h
    ws = dataclasses.replace(workcell.workspace, resolution=0.1)
    assert workcell_hash(dataclasses.replace(workcell, workspace=ws)) != h


def test_frozen(workcell: Workcell) -> None:
    with pytest.raises(AttributeError):
        workcell.name = "x"  # type: ignore[misc]
