"""The baselines behind the runtime Controller protocol: registry names, limits, faults."""

from __future__ import annotations

import numpy as np

from toolaware_core.baselines.controller import BaselineController
from toolaware_core.control.inputs import ControlInput, ObstacleState
from toolaware_core.control.registry import controller_names
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.robot import load_chain


def test_registered_names() -> None:
    names = controller_names()
    for n in ("apf", "mppi", "gt-apf", "hull-apf", "lsdf-apf", "gt-mppi", "hull-mppi", "lsdf-mppi"):
        assert n in names


def _inp(chain, q, **kw):  # noqa: ANN001, ANN003, ANN202
    T = chain.link_pose(chain.q_home + 0.2, chain.ee_frame)
    ob = ObstacleState("box", make_transform((0.5, 0.3, 0.15), (0, 0, 0)), (0.1, 0.1, 0.3))
    return ControlInput(q=q, dq=np.zeros(6), T_base_target=T, stamp=0.0, now=0.0, obstacles=(ob,), **kw)


def test_apf_command_respects_step_limits(workcell) -> None:  # noqa: ANN001
    chain = load_chain(workcell)
    c = BaselineController(workcell, chain, "gt", "apf")
    q = chain.q_home.copy()
    c.reset(q)
    for _ in range(5):
        cmd = c.compute(_inp(chain, q))
        step = np.abs(cmd.q_des - q)
        assert np.all(step <= workcell.limits.joint_speed_fraction * chain.dq_max * workcell.dt + 1e-9)
        assert not cmd.hold and cmd.diag.timings["total_ms"] > 0
        q = cmd.q_des


def test_non_finite_input_holds(workcell) -> None:  # noqa: ANN001
    chain = load_chain(workcell)
    c = BaselineController(workcell, chain, "hull", "apf")
    c.reset(chain.q_home)
    pts = np.full((10, 3), np.nan, np.float32)
    cmd = c.compute(_inp(chain, chain.q_home.copy(), points=pts))
    assert cmd.hold and cmd.diag.fault == "non_finite_input"
    np.testing.assert_allclose(cmd.q_des, chain.q_home)
