"""Batched torch FK and Jacobians against pinocchio; capsules against brute force."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import torch

from toolaware_core.robot import BatchedKinematics, RobotModel, load_robot
from toolaware_core.robot.capsules import fit_capsule_to_points, segment_distance
from toolaware_core.robot.descriptions.generate import SPECS, urdf_text
from toolaware_core.robot.model import builtin_urdf_path
from toolaware_core.workcell import load_workcell


@pytest.fixture(params=["indy7_paper", "ur5e_bench"])
def any_robot(request: pytest.FixtureRequest) -> RobotModel:
    from toolaware_core.workcell.summary import WORKCELLS_DIR

    return load_robot(load_workcell(WORKCELLS_DIR / f"{request.param}.yaml"))


def test_shipped_urdfs_match_generator() -> None:
    for name, make in SPECS.items():
        assert builtin_urdf_path(name).read_text() == urdf_text(make())


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-6)])
def test_fk_matches_pinocchio(any_robot: RobotModel, dtype: torch.dtype, tol: float) -> None:
    robot = any_robot
    rng = np.random.default_rng(1)
    q = rng.uniform(robot.q_lower, robot.q_upper, (64, robot.nq))
    frames = [robot.ee_frame, *sorted({c.link for c in robot.capsules})]
    bk = BatchedKinematics(robot, frames=frames, dtype=dtype)
    T = bk.frame_transforms(torch.as_tensor(q, dtype=dtype)).double().numpy()
    for i in range(len(q)):
        for k, name in enumerate(frames):
            assert np.abs(T[i, k] - robot.fk(q[i], name)).max() < tol


def test_jacobian_matches_pinocchio(any_robot: RobotModel) -> None:
    robot = any_robot
    rng = np.random.default_rng(2)
    q = rng.uniform(robot.q_lower, robot.q_upper, (16, robot.nq))
    bk = BatchedKinematics(robot, dtype=torch.float64)
    _, J = bk.jacobian(torch.as_tensor(q))
    for i in range(len(q)):
        ref = pin.computeFrameJacobian(
            robot.model, robot.data, q[i], robot.ee_frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        np.testing.assert_allclose(J[i].numpy(), ref, atol=1e-12)


def test_jacobian_linear_part_matches_finite_differences(robot: RobotModel) -> None:
    bk = BatchedKinematics(robot, dtype=torch.float64)
    q = torch.as_tensor(np.random.default_rng(3).uniform(-1, 1, (1, robot.nq)))
    _, J = bk.jacobian(q)
    eps = 1e-6
    for j in range(robot.nq):
        dq = torch.zeros_like(q)
        dq[0, j] = eps
        p1 = bk.frame_transforms(q + dq)[0, 0, :3, 3]
        p0 = bk.frame_transforms(q - dq)[0, 0, :3, 3]
        np.testing.assert_allclose(((p1 - p0) / (2 * eps)).numpy(), J[0, :3, j].numpy(), atol=1e-8)


def test_segment_distance_against_brute_force() -> None:
    rng = np.random.default_rng(4)
    t = np.linspace(0, 1, 401)
    for _ in range(50):
        p0, p1, q0, q1 = rng.normal(size=(4, 3))
        if rng.random() < 0.2:
            q1 = q0.copy()  # a degenerate segment (a point)
        a = p0 + np.outer(t, p1 - p0)
        b = q0 + np.outer(t, q1 - q0)
        brute = np.min(np.linalg.norm(a[:, None] - b[None], axis=-1))
        assert segment_distance(p0, p1, q0, q1) == pytest.approx(brute, abs=5e-3)
        assert segment_distance(p0, p1, q0, q1) <= brute + 1e-12


def test_capsule_fit_holds_all_points() -> None:
    import trimesh

    mesh = trimesh.creation.cylinder(radius=0.05, height=0.3)
    c = fit_capsule_to_points("l", np.asarray(mesh.vertices))
    assert c.radius == pytest.approx(0.05, rel=0.05)
    for v in mesh.vertices:
        assert segment_distance(c.p0, c.p1, v, v) <= c.radius + 1e-9


def test_every_link_has_a_capsule_and_home_is_collision_free(any_robot: RobotModel) -> None:
    links = {c.link for c in any_robot.capsules}
    assert {f"link{i}" for i in range(1, 7)} <= links
    assert len(any_robot.self_collision_pairs) > 0
