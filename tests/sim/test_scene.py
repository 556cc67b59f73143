"""MuJoCo scene: kinematics agree with the chain, servos track, collision filtering, tool changes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolaware_core.robot.chain import load_chain
from toolaware_core.sim.obstacles import ScriptedObstacle
from toolaware_core.sim.world import SimWorld
from toolaware_core.workcell import ToolBox, Workcell, load_workcell


def test_every_workcell_builds_and_mujoco_fk_matches_chain(any_workcell_path: Path) -> None:
    import mujoco

    wc = load_workcell(any_workcell_path)
    w = SimWorld(wc, camera_decimation=16)
    chain = load_chain(wc)
    rng = np.random.default_rng(0)
    bid = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_BODY, chain.joint_names[-1])
    for _ in range(5):
        q = rng.uniform(chain.q_lower, chain.q_upper) * 0.5
        w.reset(q)
        # the last joint's body frame in MuJoCo == the chain's last joint frame (world = base @ joint)
        T = np.eye(4)
        T[:3, :3] = w.data.xmat[bid].reshape(3, 3)
        T[:3, 3] = w.data.xpos[bid]
        ref = chain.T_world_base @ chain.joint_transforms(q)[-1]
        np.testing.assert_allclose(T, ref, atol=1e-9)
    # at home nothing touches (the base's contact with the table is filtered)
    w.reset()
    assert w.contacts() == type(w.contacts())(False, False)


def test_servos_track_a_step_without_steady_state_error(tiny_workcell: Workcell) -> None:
    w = SimWorld(tiny_workcell)
    q_t = w.chain.q_home + np.array([0.2, -0.2, 0.2, 0.3, -0.3, 0.5])
    w.step(q_t, 1.5)
    assert np.abs(w.q - q_t).max() < 1e-6
    assert np.abs(w.dq).max() < 1e-4
    assert w.t == pytest.approx(1.5)


def test_collision_with_obstacle_is_detected_and_clearance_is_signed(tiny_workcell: Workcell) -> None:
    w = SimWorld(tiny_workcell)
    T_ee = w.T_world_ee()
    # a box 0.3 m below the flange: clear; then one around the flange: collision
    far = SimWorld(
        tiny_workcell, (ScriptedObstacle("box", (0.1, 0.1, 0.1), tuple(T_ee[:3, 3] + [0.4, 0.4, 0])),)
    )
    assert far.clearance() > 0.2
    hit = SimWorld(tiny_workcell, (ScriptedObstacle("box", (0.1, 0.1, 0.1), tuple(T_ee[:3, 3])),))
    hit.step(hit.chain.q_home, 0.01)
    assert hit.step_contacts.body or hit.step_contacts.tool
    assert hit.clearance() < 0


def test_set_tool_resizes_geom(tiny_workcell: Workcell) -> None:
    w = SimWorld(tiny_workcell)
    tb = ToolBox(size=(0.04, 0.06, 0.3), offset=(0.0, 0.0, 0.15))
    w.set_tool(tb)
    np.testing.assert_allclose(w.model.geom_size[w.tool_geom], np.asarray(tb.size) / 2)
    # the geom centre sits at the offset in the flange frame
    T_w_f = w.T_world_ee()
    np.testing.assert_allclose(
        w.data.geom_xpos[w.tool_geom], T_w_f[:3, :3] @ tb.offset + T_w_f[:3, 3], atol=1e-9
    )


def test_physics_rate_below_500_hz_is_refused(tiny_workcell: Workcell) -> None:
    from toolaware_core.errors import ToolawareError

    with pytest.raises(ToolawareError, match="physics_hz"):
        SimWorld(tiny_workcell, physics_hz=100)
