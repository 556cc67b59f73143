"""The optional ``scene_obstacles`` field the studio writes: validation, YAML round trip, hash."""

from __future__ import annotations

import dataclasses

import pytest
import yaml

from toolaware_core.errors import WorkcellError
from toolaware_core.workcell import (
    Pose,
    SceneObstacle,
    Workcell,
    dump_workcell,
    workcell_from_dict,
    workcell_hash,
    workcell_to_dict,
)


def test_scene_obstacles_default_empty_and_old_yaml_loads(workcell: Workcell) -> None:
    data = workcell_to_dict(workcell)
    data.pop("scene_obstacles")  # a YAML written before the field existed
    wc = workcell_from_dict(data)
    assert wc.scene_obstacles == ()


def test_scene_obstacles_round_trip(workcell: Workcell) -> None:
    obs = (
        SceneObstacle("box", Pose((0.5, 0.2, 0.1)), (0.1, 0.2, 0.2), (0.0, -0.1, 0.0)),
        SceneObstacle("cylinder", Pose((0.6, -0.2, 0.15)), (0.08, 0.08, 0.3)),
    )
    wc = dataclasses.replace(workcell, scene_obstacles=obs)
    back = workcell_from_dict(yaml.safe_load(dump_workcell(wc)))
    assert back.scene_obstacles == obs


def test_scene_obstacles_do_not_change_hash(workcell: Workcell) -> None:
    wc = dataclasses.replace(workcell, scene_obstacles=(SceneObstacle(),))
    assert workcell_hash(wc) == workcell_hash(workcell)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"shape": "sphere"}, "shape"),
        ({"size": (0.1, 0.0, 0.2)}, "size"),
        ({"shape": "cylinder", "size": (0.1, 0.2, 0.3)}, "size"),
        ({"velocity": (float("nan"), 0.0, 0.0)}, "velocity"),
    ],
)
def test_scene_obstacle_invalid(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(WorkcellError) as e:
        SceneObstacle(**kwargs)  # type: ignore[arg-type]
    assert e.value.field == field


def test_scene_obstacle_yaml_error_names_path(workcell: Workcell) -> None:
    data = workcell_to_dict(workcell)
    data["scene_obstacles"] = [{"shape": "box", "size": [0.1, -1.0, 0.1]}]
    with pytest.raises(WorkcellError) as e:
        workcell_from_dict(data)
    assert e.value.field == "scene_obstacles[0].size"
