"""ToolAwareController faults: each gives a hold command (the last command) or a clear error."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.control.test_controller_fakes import FakePerception, FakePolicy
from toolaware_core.control.controller import ToolAwareController
from toolaware_core.errors import BundleError
from toolaware_core.robot import RobotModel
from toolaware_core.workcell import Workcell, workcell_hash

PTS = np.array([[0.5, 0.0, 0.3]], np.float32)


@pytest.fixture
def moving(tiny_workcell: Workcell, robot: RobotModel) -> tuple[ToolAwareController, np.ndarray, np.ndarray]:
    """A controller that has moved two ticks toward a target (so the last command != home)."""
    c = ToolAwareController(
        tiny_workcell, perception=FakePerception(0.1), policy=FakePolicy([0.0] * 6), robot=robot
    )
    c.reset(robot.q_home)
    T = robot.fk(robot.q_home + 0.2)
    q = robot.q_home.copy()
    for k in range(2):
        q = c.step(PTS, q, np.zeros(6), T, stamp=0.02 * k, now=0.02 * k).q_des
    assert np.abs(q - robot.q_home).max() > 1e-3
    return c, q, T


def _assert_hold(cmd, last: np.ndarray, fault: str) -> None:  # noqa: ANN001
    assert cmd.hold and cmd.diag.branch == "hold" and cmd.diag.fault == fault
    np.testing.assert_array_equal(cmd.q_des, last)
    assert cmd.diag.fault_message


def test_stale_cloud_holds(moving, tiny_workcell: Workcell) -> None:  # noqa: ANN001
    c, q, T = moving
    age = tiny_workcell.control.max_cloud_age_s
    cmd = c.step(PTS, q, np.zeros(6), T, stamp=1.0, now=1.0 + age + 1e-3)
    _assert_hold(cmd, q, "stale_cloud")
    assert "max_cloud_age_s" in cmd.diag.fault_message
    # a fresh cloud resumes
    assert not c.step(PTS, q, np.zeros(6), T, stamp=1.0, now=1.0 + age / 2).hold


def test_missing_cloud_holds(moving) -> None:  # noqa: ANN001
    c, q, T = moving
    _assert_hold(c.step(None, q, np.zeros(6), T, stamp=None, now=0.1), q, "no_cloud")


@pytest.mark.parametrize("where", ["points", "q", "dq", "target"])
def test_non_finite_input_holds(moving, where: str) -> None:  # noqa: ANN001
    c, q, T = moving
    pts, qq, dq, TT = PTS.copy(), q.copy(), np.zeros(6), T.copy()
    {"points": pts, "q": qq, "dq": dq, "target": TT}[where].flat[0] = np.nan
    _assert_hold(c.step(pts, qq, dq, TT, stamp=0.1, now=0.1), q, "non_finite_input")


def test_non_finite_depth_image_holds(moving, tiny_workcell: Workcell) -> None:  # noqa: ANN001
    c, q, T = moving
    w, h = tiny_workcell.cameras[0].resolution
    depth = np.full((h, w), 1.0, np.float32)
    depth[3, 4] = np.inf
    cmd = c.step(None, q, np.zeros(6), T, stamp=0.1, now=0.1, depth=depth)
    _assert_hold(cmd, q, "non_finite_input")
    assert "depth image" in cmd.diag.fault_message


def test_non_finite_tool_box_is_rejected(moving) -> None:  # noqa: ANN001
    from toolaware_core.errors import WorkcellError
    from toolaware_core.workcell import ToolBox

    with pytest.raises(WorkcellError, match="size"):
        ToolBox(size=(np.nan, 0.1, 0.1))


def test_ik_failure_holds(moving, robot: RobotModel) -> None:  # noqa: ANN001
    c, q, T = moving
    far = T.copy()
    far[:3, 3] = [3.0, 0.0, 0.5]  # 3 m away: beyond the Indy7's reach
    cmd = c.step(PTS, q, np.zeros(6), far, stamp=0.1, now=0.1)
    _assert_hold(cmd, q, "ik_failure")
    assert "unreachable" in cmd.diag.fault_message


def test_bundle_for_another_workcell_is_refused(
    tiny_workcell: Workcell, workcell: Workcell, robot: RobotModel
) -> None:
    @dataclasses.dataclass
    class Bundle:
        workcell_hash: str
        perception: object
        policy: object = None

    good = Bundle(workcell_hash(tiny_workcell), FakePerception())
    ToolAwareController(tiny_workcell, good, robot=robot)  # accepted
    bad = Bundle(workcell_hash(workcell), FakePerception())
    assert workcell_hash(workcell) != workcell_hash(tiny_workcell)
    with pytest.raises(BundleError, match="workcell_hash"):
        ToolAwareController(tiny_workcell, bad, robot=robot)


def test_bundle_file_for_another_workcell_is_refused(
    tiny_workcell: Workcell, workcell: Workcell, robot: RobotModel, tmp_path
) -> None:  # noqa: ANN001
    from toolaware_core.perception.bundle import ModelBundle

    path = ModelBundle.untrained(workcell).save(tmp_path / "other.pt")
    ToolAwareController(workcell, path, robot=robot)  # its own workcell: accepted
    with pytest.raises(BundleError, match="hash"):
        ToolAwareController(tiny_workcell, path, robot=robot)
