"""Scripted obstacle motion against hand-computed positions."""

from __future__ import annotations

import numpy as np
import pytest

from toolaware_core.errors import ToolawareError
from toolaware_core.sim.obstacles import ScriptedObstacle
from toolaware_core.workcell import Pose, SceneObstacle


def test_static_line_waypoints() -> None:
    s = ScriptedObstacle("box", (0.1, 0.1, 0.1), (1.0, 2.0, 3.0))
    np.testing.assert_allclose(s.position(5.0), [1, 2, 3])
    line = ScriptedObstacle("box", (0.1, 0.1, 0.1), (0, 0, 0), "line", (0.2, 0, 0), t0=1.0, duration=2.0)
    np.testing.assert_allclose(line.position(0.5), [0, 0, 0])
    np.testing.assert_allclose(line.position(2.0), [0.2, 0, 0])
    np.testing.assert_allclose(line.position(10.0), [0.4, 0, 0])  # stopped after 2 s
    np.testing.assert_allclose(line.velocity_at(2.0), [0.2, 0, 0], atol=1e-9)
    wp = ScriptedObstacle(
        "cylinder", (0.1, 0.1, 0.2), (0, 0, 0), "waypoints", waypoints=((1, 0, 0), (1, 1, 0)), speed=0.5
    )
    np.testing.assert_allclose(wp.position(1.0), [0.5, 0, 0])
    np.testing.assert_allclose(wp.position(3.0), [1, 0.5, 0])
    np.testing.assert_allclose(wp.position(100.0), [1, 1, 0])


def test_scene_obstacle_conversion_and_errors() -> None:
    ob = SceneObstacle("box", Pose((0.5, 0.2, 0.1)), (0.1, 0.2, 0.3), (0.0, -0.1, 0.0))
    s = ScriptedObstacle.from_scene_obstacle(ob)
    np.testing.assert_allclose(s.position(2.0), [0.5, 0.0, 0.1])
    with pytest.raises(ToolawareError, match="waypoint"):
        ScriptedObstacle("box", (0.1, 0.1, 0.1), (0, 0, 0), "waypoints")
    with pytest.raises(ToolawareError, match="allowed"):
        ScriptedObstacle("box", (0.1, 0.1, 0.1), (0, 0, 0), "spiral")  # type: ignore[arg-type]
