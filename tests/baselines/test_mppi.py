"""MPPI: cost vs a hand-computed rollout, and a tiny problem with a known optimum."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from toolaware_core.baselines.field import GroundTruthField, PerceptionInput
from toolaware_core.baselines.shapes import Primitive
from toolaware_core.control.mppi import MppiConfig, MppiController, quat_from_matrix
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.robot import load_chain


def _free(workcell):  # noqa: ANN001, ANN202
    chain = load_chain(workcell)
    f = GroundTruthField(workcell, include_fixtures=False)
    f.update(PerceptionInput(q=chain.q_home, stamp=0.0))
    return chain, f


def test_quaternion_matches_scipy() -> None:
    flip = Rotation.from_rotvec(
        [[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [np.pi * 0.7071, np.pi * 0.7071, 0]]
    )
    R = Rotation.concatenate(
        [Rotation.random(20, random_state=0), flip, flip * Rotation.from_rotvec([0.01, 0, 0])]
    )
    q = quat_from_matrix(torch.as_tensor(R.as_matrix())).numpy()
    ref = R.as_quat()[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(np.abs((q * ref).sum(-1)), 1.0, atol=1e-9)


def test_cost_matches_hand_computed_rollout(workcell) -> None:  # noqa: ANN001
    chain = load_chain(workcell)
    box = Primitive("box", make_transform((0.35, -0.187, 0.45), (0, 0, 0)), (0.1, 0.1, 0.1))
    f = GroundTruthField(workcell, include_fixtures=False)
    f.update(PerceptionInput(q=chain.q_home, stamp=0.0, obstacles=(box,)))
    cfg = MppiConfig(num_samples=2, horizon_s=0.1)
    m = MppiController(chain, f, 0.02, cfg)
    q0 = chain.q_home
    T_target = chain.link_pose(q0 + 0.2, chain.ee_frame)
    u = np.tile(np.array([0.3, -0.2, 0.1, 0.0, 0.4, -0.1]), (m.T, 1))
    got = m.costs(
        torch.as_tensor(q0, dtype=torch.float32),
        torch.as_tensor(u[None], dtype=torch.float32),
        torch.as_tensor(T_target, dtype=torch.float32),
    ).item()
    qt = Rotation.from_matrix(T_target[:3, :3]).as_quat()
    total, goal, any_coll = 0.0, 0.0, 0.0
    q = q0.copy()
    prev = np.zeros(6)
    for t in range(m.T):
        q = q + u[t] * 0.02
        T = chain.link_pose(q, chain.ee_frame)
        goal = cfg.w_pos * np.linalg.norm(T[:3, 3] - T_target[:3, 3]) + cfg.w_rot * 2 * np.arccos(
            min(abs(Rotation.from_matrix(T[:3, :3]).as_quat() @ qt), 1 - 1e-7)
        )
        centres = m.spheres.centres(torch.as_tensor(q[None], dtype=torch.float32))[0]
        d = (f.distance(centres) - m.spheres.radius).numpy().astype(float)
        coll = cfg.w_coll * np.maximum(cfg.margin - d, 0).sum() / cfg.margin + cfg.w_hit * float(d.min() < 0)
        smooth = cfg.w_smooth * ((u[t] - prev) ** 2).sum() * 0.02
        prev = u[t]
        any_coll += coll
        total += cfg.gamma**t * (goal + coll + smooth)
    total += cfg.w_terminal * goal
    assert any_coll > 0  # the rollout passes near the box, so the collision term is exercised
    np.testing.assert_allclose(got, total, rtol=1e-4)


def test_reaches_known_optimum(workcell) -> None:  # noqa: ANN001
    chain, f = _free(workcell)
    m = MppiController(chain, f, 0.02, MppiConfig(num_samples=256, seed=1))
    q_goal = chain.q_home + np.array([0.2, -0.15, 0.2, 0.1, 0.15, -0.2])
    T = chain.link_pose(q_goal, chain.ee_frame)
    q = chain.q_home.copy()
    m.reset(q)
    err0 = np.linalg.norm(chain.link_pose(q, chain.ee_frame)[:3, 3] - T[:3, 3])
    for _ in range(120):
        q = m.step(q, T)
    err = np.linalg.norm(chain.link_pose(q, chain.ee_frame)[:3, 3] - T[:3, 3])
    assert err < 0.02 and err < err0 / 8  # sampling noise leaves centimetre-level jitter at 256 samples


def test_noise_is_smooth_and_bounded(workcell) -> None:  # noqa: ANN001
    chain, f = _free(workcell)
    m = MppiController(chain, f, 0.02, dataclasses.replace(MppiConfig(), num_samples=64))
    eps = m.sample_noise(64)
    assert eps.shape == (64, 25, 6)
    jump = (eps[:, 1:] - eps[:, :-1]).abs().max()
    assert jump < eps.abs().max() / 2  # interpolated between 4 knots: no white-noise jumps


def _gt_field(workcell):  # noqa: ANN001, ANN202
    chain = load_chain(workcell)
    box = Primitive("box", make_transform((0.45, 0.1, 0.3), (0, 0, 0.3)), (0.1, 0.2, 0.3))
    f = GroundTruthField(workcell)
    f.update(PerceptionInput(q=chain.q_home, stamp=0.0, obstacles=(box,)))
    return chain, f


def test_lean_fk_matches_batched_kinematics(workcell) -> None:  # noqa: ANN001
    chain, f = _gt_field(workcell)
    m = MppiController(chain, f, 0.02, MppiConfig(num_samples=8))
    q = torch.as_tensor(np.random.default_rng(0).uniform(-2, 2, (50, chain.nq)), dtype=torch.float32)
    R, p = m.joint_frames(q)
    T = m.kin.joint_transforms(q)
    torch.testing.assert_close(R, T[..., :3, :3], atol=2e-6, rtol=0)
    torch.testing.assert_close(p, T[..., :3, 3], atol=2e-6, rtol=0)


def test_gathered_spheres_give_the_grouped_costs(workcell) -> None:  # noqa: ANN001
    chain, f = _gt_field(workcell)
    tool = ((0.08, 0.1, 0.12), (0.0, 0.0, 0.06))
    m = MppiController(chain, f, 0.02, MppiConfig(num_samples=64), tool=tool)
    q0 = torch.as_tensor(chain.q_home, dtype=torch.float32)
    T = torch.as_tensor(chain.link_pose(chain.q_home + 0.1, chain.ee_frame), dtype=torch.float32)
    u = m.sample_noise(64) * 3
    m.gather_spheres = False
    grouped = m.costs(q0, u, T)
    m.gather_spheres = True
    gathered = m.costs(q0, u, T)
    torch.testing.assert_close(gathered, grouped, rtol=1e-5, atol=1e-4)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_step_synchronizes_only_for_the_command(workcell) -> None:  # noqa: ANN001
    import warnings

    chain, f = _gt_field(workcell)
    m = MppiController(chain, f, 0.02, MppiConfig(num_samples=256), device="cuda")
    q = chain.q_home.copy()
    T = chain.link_pose(q + 0.1, chain.ee_frame)
    m.step(q, T)  # first query copies the field's tensors
    f.update(PerceptionInput(q=q, stamp=0.02, obstacles=tuple(f.prims)))
    torch.cuda.set_sync_debug_mode("warn")
    try:
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            m.step(q, T)
    finally:
        torch.cuda.set_sync_debug_mode(0)
    syncs = [x for x in w if "synchroniz" in str(x.message)]
    assert len(syncs) <= 1, [str(x.message) for x in syncs]
