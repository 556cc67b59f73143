"""Simulated RobotDriver and DepthSource satisfy the protocols and behave as documented."""

from __future__ import annotations

import numpy as np
import pytest

from toolaware_core.drivers import DepthSource, RobotDriver
from toolaware_core.drivers.sim import SimDepthSource, SimRobotDriver
from toolaware_core.sim.world import SimWorld
from toolaware_core.workcell import Workcell


def test_protocols_and_behaviour(tiny_workcell: Workcell) -> None:
    w = SimWorld(tiny_workcell)
    arm, cam = SimRobotDriver(w), SimDepthSource(w)
    assert isinstance(arm, RobotDriver) and isinstance(cam, DepthSource)
    assert cam.latest() is None
    s = arm.read_state()
    np.testing.assert_allclose(s.q, w.chain.q_home)
    q_t = s.q + 0.1
    arm.send_target(q_t)
    w.step(arm.target, 1.0)
    np.testing.assert_allclose(arm.read_state().q, q_t, atol=1e-6)
    assert arm.read_state().stamp == pytest.approx(1.0)
    arm.hold()
    np.testing.assert_allclose(arm.target, w.q)
    with pytest.raises(ValueError, match="finite"):
        arm.send_target(np.full(6, np.nan))
    pc = cam.capture()
    assert cam.latest() is pc and pc.stamp == pytest.approx(1.0) and pc.points.shape[1] == 3
    assert pc.camera == tiny_workcell.cameras[0].name
