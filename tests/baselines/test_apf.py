"""APF: potential gradient vs finite differences; convergence in free space; repulsion pushes away."""

from __future__ import annotations

import numpy as np
import torch

from toolaware_core.baselines.field import GroundTruthField, PerceptionInput
from toolaware_core.baselines.shapes import Primitive
from toolaware_core.control.apf import ApfConfig, ApfController
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.robot import load_chain


def _setup(workcell, obstacles=()):  # noqa: ANN001, ANN202
    chain = load_chain(workcell)
    f = GroundTruthField(workcell, include_fixtures=False)
    f.update(PerceptionInput(q=chain.q_home, stamp=0.0, obstacles=tuple(obstacles)))
    return chain, f


def test_gradient_matches_finite_differences(workcell) -> None:  # noqa: ANN001
    chain, f = _setup(
        workcell, [Primitive("box", make_transform((0.45, -0.1, 0.35), (0, 0, 0.3)), (0.1, 0.1, 0.2))]
    )
    apf = ApfController(chain, f, 0.02, ApfConfig(d0=0.3), tool=((0.08, 0.12, 0.15), (0.0, 0.0, 0.075)))
    q = chain.q_home + np.array([0.1, 0.2, -0.1, 0.1, 0.2, 0.0])
    q[0] = chain.q_upper[0] - 0.1  # inside the joint-limit influence too
    U, g = apf.potential_grad(q)
    assert U > 0 and np.linalg.norm(g) > 0
    eps = 1e-6
    fd = np.zeros(6)
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = eps
        up = float(apf.potential(torch.as_tensor(q + dq)))
        dn = float(apf.potential(torch.as_tensor(q - dq)))
        fd[j] = (up - dn) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-8)


def test_converges_in_free_space(workcell) -> None:  # noqa: ANN001
    chain, f = _setup(workcell)
    apf = ApfController(chain, f, 0.02)
    q_goal = chain.q_home + np.array([0.3, -0.2, 0.3, 0.2, 0.2, -0.3])
    T = chain.link_pose(q_goal, chain.ee_frame)
    q = chain.q_home.copy()
    for _ in range(300):
        q_new = apf.step(q, T)
        assert np.all(np.abs(q_new - q) <= 0.8 * chain.dq_max * 0.02 + 1e-9)
        q = q_new
    assert np.linalg.norm(chain.link_pose(q, chain.ee_frame)[:3, 3] - T[:3, 3]) < 1e-3


def test_repulsion_moves_robot_away_from_obstacle(workcell) -> None:  # noqa: ANN001
    chain = load_chain(workcell)
    q = chain.q_home.copy()
    T_flange = chain.link_pose(q, chain.ee_frame)
    p = T_flange[:3, 3] + np.array([0.0, 0.0, -0.23])
    _, f = _setup(workcell, [Primitive("box", make_transform(p, (0, 0, 0)), (0.1, 0.1, 0.1))])
    apf = ApfController(chain, f, 0.02, tool=((0.08, 0.12, 0.15), (0.0, 0.0, 0.075)))
    before = apf.clearance(q)
    for _ in range(20):
        q = apf.step(q, T_flange)  # the target is where it stands: only repulsion acts
    assert apf.clearance(q) > before + 0.01
