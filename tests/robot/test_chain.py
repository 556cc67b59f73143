"""The pinocchio-free kinematic chain agrees with pinocchio and imports without it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from toolaware_core.robot import RobotModel, load_chain
from toolaware_core.workcell import Workcell


def test_chain_fk_matches_pinocchio(robot: RobotModel) -> None:
    chain = robot.chain
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(chain.q_lower, chain.q_upper)
        for link in ("link3", "link6", chain.ee_frame):
            np.testing.assert_allclose(chain.link_pose(q, link), robot.fk(q, link), atol=1e-12)
        np.testing.assert_allclose(chain.capsule_segments(q), robot.capsule_segments(q), atol=1e-12)


def test_chain_limits_match_pinocchio_model(robot: RobotModel) -> None:
    np.testing.assert_allclose(robot.model.lowerPositionLimit, robot.chain.q_lower)
    np.testing.assert_allclose(robot.model.velocityLimit, robot.chain.dq_max)
    assert [robot.model.names[i] for i in range(1, robot.model.njoints)] == robot.chain.joint_names


def test_load_chain_same_as_robot_chain(workcell: Workcell, robot: RobotModel) -> None:
    chain = load_chain(workcell)
    np.testing.assert_allclose(chain.T_parent_joint, robot.chain.T_parent_joint)
    assert len(chain.capsules) == len(robot.capsules)
    assert chain.self_collision_pairs() == robot.self_collision_pairs


def test_training_kinematics_import_without_pinocchio() -> None:
    code = (
        "import sys; sys.modules['pinocchio'] = None; sys.modules['yourdfpy'] = None; sys.modules['trimesh'] = None\n"
        "import torch\n"
        "from toolaware_core.workcell import load_workcell\n"
        "from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH\n"
        "from toolaware_core.robot import load_chain, BatchedKinematics\n"
        "chain = load_chain(load_workcell(DEFAULT_WORKCELL_PATH))\n"
        "T = BatchedKinematics(chain).frame_transforms(torch.zeros(2, chain.nq))\n"
        "print(T.shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "torch.Size([2, 1, 4, 4])" in out.stdout
