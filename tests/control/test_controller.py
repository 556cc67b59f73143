"""ToolAwareController: the switch, the limits, memory and proprioception, against independent references."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.control.test_controller_fakes import FakePerception, FakePolicy
from toolaware_core.control.controller import ControllerConfig, ToolAwareController
from toolaware_core.perception.features import JOINT_HISTORY, MODE_ENGAGE, MODE_PROTECTIVE
from toolaware_core.perception.voxelizer import VoxelGridSpec, voxelize_numpy
from toolaware_core.robot import RobotModel
from toolaware_core.workcell import ToolBox, Workcell


def _target(robot: RobotModel, dq: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    q_goal = robot.q_home + np.array([dq, -dq, dq, dq, -dq, dq])
    return q_goal, robot.fk(q_goal)


def _ctrl(wc: Workcell, robot: RobotModel, perception: FakePerception, policy: FakePolicy | None = None):
    c = ToolAwareController(wc, perception=perception, policy=policy, robot=robot, config=ControllerConfig())
    c.reset(robot.q_home)
    return c


def _cloud(wc: Workcell) -> np.ndarray:
    # a few points inside the workspace box, one outside
    return np.array(
        [[0.52, 0.03, 0.33], [0.33, -0.17, 0.07], [0.72, 0.43, 0.57], [3.0, 3.0, 3.0]], np.float32
    )


def test_ik_branch_reaches_target_to_a_hundredth_of_a_mm(tiny_workcell: Workcell, robot: RobotModel) -> None:
    ctrl = _ctrl(tiny_workcell, robot, FakePerception(v_body=0.1, v_tool=0.2), FakePolicy([0.01] * 6))
    _, T = _target(robot)
    q = robot.q_home.copy()
    for k in range(60):
        cmd = ctrl.step(_cloud(tiny_workcell), q, np.zeros(6), T, stamp=0.02 * k, now=0.02 * k)
        assert cmd.diag.branch == "ik" and not cmd.hold
        q = cmd.q_des  # a perfect position-tracking arm
    err = np.linalg.norm(robot.fk(q)[:3, 3] - T[:3, 3])
    assert err < 1e-5 * 1e-3  # 0.01 mm
    assert cmd.diag.ik_pos_err < 1e-6


def test_rl_branch_uses_policy_output(tiny_workcell: Workcell, robot: RobotModel) -> None:
    a = [0.002, -0.001, 0.0015, 0.0, 0.001, -0.002]
    ctrl = _ctrl(tiny_workcell, robot, FakePerception(v_body=0.95, v_tool=0.1), FakePolicy(a))
    _, T = _target(robot)
    q = robot.q_home.copy()
    cmd = ctrl.step(_cloud(tiny_workcell), q, np.zeros(6), T, stamp=0.0, now=0.0)
    assert cmd.diag.branch == "rl"
    np.testing.assert_allclose(cmd.q_des, q + np.array(a, np.float32), atol=1e-9)
    assert cmd.diag.v == pytest.approx(0.95)


@pytest.mark.parametrize(("mode", "branch"), [("engage", "ik"), ("protective", "rl")])
def test_mode_decides_whether_tool_critic_counts(
    tiny_workcell: Workcell, robot: RobotModel, mode: str, branch: str
) -> None:
    ctrl = _ctrl(tiny_workcell, robot, FakePerception(v_body=0.3, v_tool=0.9), FakePolicy([0.0] * 6))
    _, T = _target(robot)
    cmd = ctrl.step(_cloud(tiny_workcell), robot.q_home, np.zeros(6), T, mode=mode, stamp=0.0, now=0.0)  # type: ignore[arg-type]
    assert cmd.diag.branch == branch
    assert cmd.diag.v == pytest.approx(0.3 if mode == "engage" else 0.9)
    assert cmd.diag.mode == mode


def test_limits_hold_for_a_wild_policy(tiny_workcell: Workcell, robot: RobotModel) -> None:
    ctrl = _ctrl(
        tiny_workcell, robot, FakePerception(v_body=0.99), FakePolicy([3.0, -3.0, 3.0, -3.0, 3.0, -3.0])
    )
    _, T = _target(robot)
    dt = tiny_workcell.dt
    cap = robot.dq_max * tiny_workcell.limits.joint_speed_fraction * dt
    q = robot.q_home.copy()
    for k in range(200):
        cmd = ctrl.step(_cloud(tiny_workcell), q, np.zeros(6), T, stamp=k * dt, now=k * dt)
        step = cmd.q_des - q
        assert np.all(np.abs(step) <= cap + 1e-12)
        assert np.all(cmd.q_des >= robot.q_lower) and np.all(cmd.q_des <= robot.q_upper)
        ee = np.linalg.norm(robot.fk(cmd.q_des)[:3, 3] - robot.fk(q)[:3, 3])
        assert ee <= tiny_workcell.limits.ee_speed * dt * 1.05  # first-order limit, 5 % curvature slack
        q = cmd.q_des
    # the command still moved every joint the way the residual pushes it
    np.testing.assert_array_equal(np.sign(q - robot.q_home), np.sign([3.0, -3.0, 3.0, -3.0, 3.0, -3.0]))


def test_voxels_and_occupancy_memory(tiny_workcell: Workcell, robot: RobotModel) -> None:
    perc = FakePerception(v_body=0.1)
    ctrl = _ctrl(tiny_workcell, robot, perc, FakePolicy([0.0] * 6))
    _, T = _target(robot)
    pts = _cloud(tiny_workcell)
    c1 = ctrl.step(pts, robot.q_home, np.zeros(6), T, stamp=0.0, now=0.0)
    ref = voxelize_numpy(pts, VoxelGridSpec.from_workcell(tiny_workcell))
    assert ref.sum() == 3
    np.testing.assert_array_equal(perc.calls[0][0][0].numpy(), ref)
    np.testing.assert_array_equal(c1.diag.occupancy > 0.5, ref > 0.5)
    # an empty cloud next: the previous prediction is fed back and remembered
    c2 = ctrl.step(np.zeros((0, 3), np.float32), robot.q_home, np.zeros(6), T, stamp=0.02, now=0.02)
    np.testing.assert_array_equal(perc.calls[1][1][0].numpy() > 0.5, ref > 0.5)
    np.testing.assert_array_equal(c2.diag.occupancy > 0.5, ref > 0.5)
    ctrl.reset(robot.q_home)
    c3 = ctrl.step(np.zeros((0, 3), np.float32), robot.q_home, np.zeros(6), T, stamp=0.04, now=0.04)
    assert (c3.diag.occupancy > 0.5).sum() == 0
    assert set(c1.diag.timings) >= {"voxelize_ms", "inference_ms", "ik_ms", "total_ms"}


def test_tool_mode_target_enter_proprio_each_tick(tiny_workcell: Workcell, robot: RobotModel) -> None:
    perc = FakePerception(v_body=0.1)
    ctrl = _ctrl(tiny_workcell, robot, perc, FakePolicy([0.0] * 6))
    _, T = _target(robot)
    pts = _cloud(tiny_workcell)
    q1 = robot.q_home + 0.01
    ctrl.step(pts, robot.q_home, np.zeros(6), T, stamp=0.0, now=0.0, mode="protective")
    tb = ToolBox(size=(0.05, 0.06, 0.07), offset=(0.01, 0.0, 0.04))
    ctrl.step(pts, q1, np.zeros(6), robot.fk(q1), tool_box=tb, mode="engage", stamp=0.02, now=0.02)
    p0, p1 = perc.calls[0][2][0].numpy(), perc.calls[1][2][0].numpy()
    nq, H = 6, JOINT_HISTORY
    assert p0[-1] == MODE_PROTECTIVE and p1[-1] == MODE_ENGAGE
    np.testing.assert_allclose(p1[-7:-4], tb.size, atol=1e-7)
    np.testing.assert_allclose(p1[-4:-1], tb.offset, atol=1e-7)
    # history: newest first
    np.testing.assert_allclose(p1[:nq], q1, atol=1e-6)
    np.testing.assert_allclose(p1[nq : 2 * nq], robot.q_home, atol=1e-6)
    # EE and target positions (pinocchio reference)
    np.testing.assert_allclose(p1[H * nq : H * nq + 3], robot.fk(q1)[:3, 3], atol=1e-6)
    np.testing.assert_allclose(p1[H * nq + 9 : H * nq + 12], robot.fk(q1)[:3, 3], atol=1e-6)


def test_depth_input_equals_points_input(tiny_workcell: Workcell, robot: RobotModel) -> None:
    from toolaware_core.perception.voxelizer import depth_to_points

    cam = tiny_workcell.cameras[0]
    w, h = cam.resolution
    depth = np.full((h, w), 1.2, np.float32)
    depth[::3, ::5] = 0.0  # no return
    perc = FakePerception(v_body=0.1)
    ctrl = _ctrl(tiny_workcell, robot, perc, FakePolicy([0.0] * 6))
    _, T = _target(robot)
    ctrl.step(depth=depth, q=robot.q_home, dq=np.zeros(6), T_base_target=T, stamp=0.0, now=0.0)
    pts = depth_to_points(depth, cam)
    assert len(pts) == (depth > 0).sum()
    # each point lies 1.2 m along the optical axis from the camera
    from toolaware_core.geometry.transforms import make_transform

    Tc = make_transform(cam.pose.xyz, cam.pose.rpy)
    z = (pts - Tc[:3, 3]) @ Tc[:3, 2]
    np.testing.assert_allclose(z, 1.2, atol=1e-5)
    ref = voxelize_numpy(pts, VoxelGridSpec.from_workcell(tiny_workcell))
    np.testing.assert_array_equal(perc.calls[0][0][0].numpy(), ref)


def test_chain_kinematics_backend_matches_pinocchio(tiny_workcell: Workcell, robot: RobotModel) -> None:
    from toolaware_core.control.kin_backend import ChainKinematics, PinocchioKinematics

    ck, pk = ChainKinematics(robot.chain), PinocchioKinematics(robot)
    q_goal, T = _target(robot, 0.3)
    q0 = robot.q_home + 0.05
    np.testing.assert_allclose(ck.fk(q0), pk.fk(q0), atol=1e-12)
    np.testing.assert_allclose(ck.jac_lin(q0), pk.jac_lin(q0), atol=1e-10)
    q, ok, err = ck.ik(T, q0)
    assert ok and err < 1e-6
    assert np.linalg.norm(robot.fk(q)[:3, 3] - T[:3, 3]) < 1e-6
    _ = torch  # keep torch import for the fakes' dtype


def test_registry_lists_builtins_and_rejects_unknown(tiny_workcell: Workcell, robot: RobotModel) -> None:
    from toolaware_core.control.registry import controller_names, make_controller, register_controller
    from toolaware_core.errors import ToolawareError

    assert {"ours", "ik"} <= set(controller_names())
    with pytest.raises(ToolawareError, match="allowed"):
        make_controller("nope", tiny_workcell, robot)
    with pytest.raises(ToolawareError, match="not yet registered"):
        register_controller("ik", lambda wc, r: None)  # type: ignore[arg-type,return-value]
    ik = make_controller("ik", tiny_workcell, robot)
    ik.reset(robot.q_home)
    _, T = _target(robot)
    from toolaware_core.control.inputs import ControlInput

    q = robot.q_home.copy()
    for _ in range(60):
        q = ik.compute(ControlInput(q=q, dq=np.zeros(6), T_base_target=T)).q_des
    assert np.linalg.norm(robot.fk(q)[:3, 3] - T[:3, 3]) < 1e-8


def test_frozen_perception_gives_the_same_commands(tiny_workcell: Workcell, robot: RobotModel) -> None:
    from toolaware_core.perception.model import FrozenPerception

    pts = _cloud(tiny_workcell)
    _, T = _target(robot)
    out = []
    for freeze in (False, True):
        c = ToolAwareController(tiny_workcell, robot=robot, config=ControllerConfig(freeze=freeze))
        assert isinstance(c.perception, FrozenPerception) == freeze
        c.reset(robot.q_home)
        q = robot.q_home.copy()
        for k in range(3):
            cmd = c.step(pts, q, np.zeros(6), T, stamp=0.02 * k, now=0.02 * k)
            q = cmd.q_des
        out.append((q, cmd.diag.v_body, cmd.diag.occupancy))
    np.testing.assert_allclose(out[0][0], out[1][0], atol=1e-9)
    assert out[0][1] == pytest.approx(out[1][1], abs=1e-6)
    np.testing.assert_allclose(out[0][2], out[1][2], atol=1e-6)  # type: ignore[arg-type]
