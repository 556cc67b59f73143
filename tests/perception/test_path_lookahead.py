"""The critic's path look-ahead (perception/path_lookahead.py): the nominal IK's future path from the
proprio vector, and the path's clearance to a set of cells."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest
import torch

from toolaware_core.perception.config import PerceptionConfig, PerceptionConfigError
from toolaware_core.perception.model import FrozenPerception, PerceptionModel
from toolaware_core.perception.path_lookahead import NominalPath, path_clearances, target_pose_from_proprio
from toolaware_core.perception.self_geometry import SelfDistance
from toolaware_core.perception.train import warm_start
from toolaware_core.world import BatchedWorld, WorldConfig
from toolaware_core.world.nominal_ik import diff_ik_step_batched

from .test_batch1 import _proprio, _randomize, load_chain_cached


def _world(wc, n: int = 4) -> tuple[BatchedWorld, torch.Tensor]:  # noqa: ANN001
    """A world 3 ticks into its episodes (joint history and target off the start pose), its proprio."""
    world = BatchedWorld(wc, n, "cpu", seed=7, config=WorldConfig(target_pool=16))
    obs = world.reset()
    for _ in range(3):
        obs = world.step(world.nominal_action()).obs
    return world, obs.proprio


def test_the_target_pose_comes_back_from_the_proprio_vector(tiny_workcell) -> None:  # noqa: ANN001
    world, proprio = _world(tiny_workcell)
    T = target_pose_from_proprio(proprio, world.nq)
    torch.testing.assert_close(T, world.T_base_target.to(T.dtype), atol=1e-5, rtol=0)


def test_one_path_step_of_one_tick_is_the_worlds_nominal_action(tiny_workcell) -> None:  # noqa: ANN001
    world, proprio = _world(tiny_workcell)
    chain = load_chain_cached(PerceptionModel.from_workcell(tiny_workcell))
    path = NominalPath.from_workcell(tiny_workcell, chain, steps=1, stride_ticks=1)
    got = path(proprio, SelfDistance.from_workcell(tiny_workcell, chain))
    assert got.shape == (4, 1, world.nq)
    torch.testing.assert_close(got[:, 0], world.nominal_action().to(got.dtype), atol=1e-5, rtol=0)


def test_the_path_chains_coarse_ik_steps_toward_the_target(tiny_workcell) -> None:  # noqa: ANN001
    world, proprio = _world(tiny_workcell)
    chain = load_chain_cached(PerceptionModel.from_workcell(tiny_workcell))
    path = NominalPath.from_workcell(tiny_workcell, chain, steps=4, stride_ticks=5)
    got = path(proprio, SelfDistance.from_workcell(tiny_workcell, chain))
    q = world.q.clone()
    for k in range(4):  # the world's own IK, each step 5 ticks long
        q = diff_ik_step_batched(
            world.kin, q, world.T_base_target, 5 * world.dt, world.q_lower, world.q_upper, world.dq_max,
            world.ik_cfg,
        )  # fmt: skip
        torch.testing.assert_close(got[:, k], q.to(got.dtype), atol=1e-4, rtol=0)

    # the flange comes nearer the target along the path
    def err(qq: torch.Tensor) -> np.ndarray:
        return np.array([np.linalg.norm(chain.link_pose(x, chain.ee_frame)[:3, 3] - t[:3, 3])
                         for x, t in zip(qq.double().numpy(), world.T_base_target.double().numpy())])  # fmt: skip

    assert np.all(err(got[:, -1]) <= err(world.q) + 1e-6)


def test_with_a_target_velocity_each_step_steers_toward_the_moved_target(tiny_workcell) -> None:  # noqa: ANN001
    """``path_target_motion``: step k steers toward the target moved on by k step lengths at the given
    velocity (the world's own IK toward those targets); a zero velocity is the fixed target's path."""
    world, proprio = _world(tiny_workcell)
    chain = load_chain_cached(PerceptionModel.from_workcell(tiny_workcell))
    path = NominalPath.from_workcell(tiny_workcell, chain, steps=4, stride_ticks=5)
    sd = SelfDistance.from_workcell(tiny_workcell, chain)
    v = torch.tensor([[0.25, 0.0, 0.0], [0.0, -0.3, 0.1], [0.0, 0.0, 0.0], [-0.1, 0.2, -0.2]])
    got = path(proprio, sd, v)
    q = world.q.clone()
    for k in range(4):
        T = world.T_base_target.clone()
        T[:, :3, 3] += v * (5 * world.dt * (k + 1))
        q = diff_ik_step_batched(
            world.kin, q, T, 5 * world.dt, world.q_lower, world.q_upper, world.dq_max, world.ik_cfg
        )
        torch.testing.assert_close(got[:, k], q.to(got.dtype), atol=1e-4, rtol=0)
    fixed = path(proprio, sd)
    torch.testing.assert_close(got[2], fixed[2])  # the env with zero velocity
    assert float((got[[0, 1, 3]] - fixed[[0, 1, 3]]).abs().max()) > 1e-3


def test_path_clearances_match_a_loop_over_envs_poses_and_cells(workcell) -> None:  # noqa: ANN001
    m = PerceptionModel.from_workcell(workcell, PerceptionConfig(critic_path=True)).eval()
    assert m.self_distance is not None
    rng = np.random.default_rng(3)
    chain = load_chain_cached(m)
    n, k, clip = 3, 2, 0.3
    pr = torch.cat([_proprio(chain, rng) for _ in range(n)])
    path_q = pr[:, None, : chain.nq] + torch.as_tensor(
        rng.normal(0, 0.3, (n, k, chain.nq)), dtype=torch.float32
    )
    M = math.prod(m.grid_shape)
    cells = [torch.as_tensor(rng.random((n, M)) < p) for p in (0.02, 0.3)]
    cells[0][1] = False  # an env without a cell in the set: every distance clips to 1
    got = path_clearances(m.self_distance, pr, path_q, cells, clip).numpy()
    assert got.shape == (n, 2 * 2 * k)
    want = np.zeros_like(got)
    for i in range(n):
        for j in range(k):
            p1 = pr[i : i + 1].clone()
            p1[0, : chain.nq] = path_q[i, j]  # the pose on the path, joint history and the rest kept
            db, dt = (x[0].numpy() for x in m.self_distance.parts(p1))
            for s, c in enumerate(cells):
                on = c[i].numpy()
                for part, d in enumerate((db, dt)):
                    near = min(float(d[on].min()) if on.any() else clip, clip)
                    want[i, (2 * s + part) * k + j] = max(near, 0.0) / clip
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert np.all(got[1, : 2 * k] == 1.0) and np.all(got[:, 2 * k :] < 1.0)
    for i in range(n):  # batch 1 measures its own cells (another code path), the same values
        one = path_clearances(
            m.self_distance, pr[i : i + 1], path_q[i : i + 1], [c[i : i + 1] for c in cells], clip
        )
        np.testing.assert_allclose(one.numpy()[0], want[i], atol=1e-6)
    none = [torch.zeros(1, M, dtype=torch.bool)] * 2  # no cell at all: every distance clips
    assert torch.all(path_clearances(m.self_distance, pr[:1], path_q[:1], none, clip) == 1.0)
    assert torch.all(
        path_clearances(m.self_distance, pr[:2], path_q[:2], [x.expand(2, M) for x in none], clip) == 1.0
    )


def test_path_features_count_only_cells_off_the_shell_and_the_fixtures(workcell) -> None:  # noqa: ANN001
    m = PerceptionModel.from_workcell(workcell, PerceptionConfig(critic_path=True, path_steps=2)).eval()
    assert m.self_distance is not None and m.nominal_path is not None
    rng = np.random.default_rng(5)
    chain = load_chain_cached(m)
    pr = torch.cat([_proprio(chain, rng) for _ in range(2)])
    M = math.prod(m.grid_shape)
    occ = torch.as_tensor(rng.normal(-1.5, 1.0, (2, *m.grid_shape)), dtype=torch.float32)
    prev = torch.as_tensor(rng.random((2, *m.grid_shape)) < 0.07, dtype=torch.float32)
    db, dt = m.self_distance.parts(pr)
    got = m.path_features(occ, prev, pr, db, dt)
    keep = (torch.minimum(db, dt) > m.config.measured_inner_m) & (m.measured_mask.reshape(1, M) > 0)
    cells = [(occ.reshape(2, M) > 0) & keep, (prev.reshape(2, M) > 0.5) & keep]
    want = path_clearances(
        m.self_distance, pr, m.nominal_path(pr, m.self_distance), cells, m.config.path_clip_m
    )
    torch.testing.assert_close(got, want)
    # env 1's arm is in the grid: cells inside its shell or on a fixture change nothing, open ones do
    inner = ~keep[1]
    assert inner.sum() > 0 and (inner & (m.measured_mask.reshape(-1) > 0)).sum() > 0
    occ2 = occ.clone().reshape(2, M)
    occ2[1, inner] = 5.0
    torch.testing.assert_close(m.path_features(occ2.reshape(occ.shape), prev, pr, db, dt), got)
    occ2[1, keep[1]] = 5.0
    more = m.path_features(occ2.reshape(occ.shape), prev, pr, db, dt)
    k = m.config.path_steps
    assert torch.all(more[1, : 2 * k] <= got[1, : 2 * k]) and torch.any(more[1, : 2 * k] < got[1, : 2 * k])
    torch.testing.assert_close(more[1, 2 * k :], got[1, 2 * k :])  # the memory's cells are another set


def test_a_path_model_warm_started_from_one_without_computes_the_same_values(tiny_workcell) -> None:  # noqa: ANN001
    src = _randomize(PerceptionModel.from_workcell(tiny_workcell), 5)
    m = PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(critic_path=True)).eval()
    warm_start(m, src)
    rng = np.random.default_rng(2)
    chain = load_chain_cached(m)
    pr = torch.cat([_proprio(chain, rng) for _ in range(3)])
    x = torch.as_tensor(rng.random((3, *m.grid_shape)) < 0.2, dtype=torch.float32)
    with torch.no_grad():
        a, b = src(x, x * 0.5, pr), m(x, x * 0.5, pr)
        m.critic[0].weight[:, -4 * m.config.path_steps :].normal_(0, 1.0)  # now the path inputs count
        c = m(x, x * 0.5, pr)
    torch.testing.assert_close(b.v_body_logit, a.v_body_logit)
    torch.testing.assert_close(b.v_tool_logit, a.v_tool_logit)
    assert not torch.allclose(c.v_body_logit, a.v_body_logit)
    frozen = FrozenPerception(m)
    assert frozen.graph == "batch1" and frozen.kinematics == "warp"  # the path's IK in the warp launch
    with torch.no_grad():
        f = frozen(x[:1], x[:1] * 0.5, pr[:1])
    np.testing.assert_allclose(float(f.v_body_logit.reshape(-1)[0]), float(c.v_body_logit[0]), atol=1e-4)
    with torch.no_grad():  # a traced batch > 1 measures the whole grid (no count baked in)
        f3 = FrozenPerception(m, batch=3)(x, x * 0.5, pr)
    torch.testing.assert_close(f3.v_body_logit, c.v_body_logit, atol=1e-4, rtol=0)
    torch.testing.assert_close(f3.v_tool_logit, c.v_tool_logit, atol=1e-4, rtol=0)


def test_the_cli_flag_turns_the_path_look_ahead_on(tiny_workcell) -> None:  # noqa: ANN001
    from app.commands import train_perception as cmd

    p = argparse.ArgumentParser()
    cmd.add_arguments(p)
    cfg = cmd._model_config(p.parse_args(["--critic-path"]), tiny_workcell)
    assert cfg is not None and cfg.critic_path and not cfg.path_target_motion
    assert not PerceptionConfig().critic_path
    cfg = cmd._model_config(p.parse_args(["--critic-path", "--path-target-motion"]), tiny_workcell)
    assert cfg is not None and cfg.critic_path and cfg.path_target_motion


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"critic_path": True, "critic_measured": False}, "critic_path"),
        ({"path_target_motion": True}, "path_target_motion"),
        ({"path_steps": 0}, "path_steps"),
        ({"path_stride_ticks": 1.5}, "path_stride_ticks"),
        ({"path_clip_m": 0.01}, "path_clip_m"),
        ({"path_clip_m": float("nan")}, "path_clip_m"),
    ],
)
def test_path_config_errors_name_the_field(kw: dict, field: str) -> None:
    with pytest.raises(PerceptionConfigError, match=field):
        PerceptionConfig(**kw)


def test_a_path_model_bundle_loads_with_its_path(tiny_workcell, tmp_path) -> None:  # noqa: ANN001
    from toolaware_core.perception.bundle import ModelBundle

    cfg = PerceptionConfig(critic_path=True, path_steps=3, path_stride_ticks=4)
    b = ModelBundle.untrained(tiny_workcell, cfg, seed=2)
    _randomize(b.perception, 4)
    c = ModelBundle.load(b.save(tmp_path / "m.pt"), tiny_workcell)
    assert c.perception.nominal_path is not None and c.perception.config.path_steps == 3
    assert c.perception.nominal_path.step_s == pytest.approx(4 * tiny_workcell.dt)
    rng = np.random.default_rng(6)
    pr = torch.cat([_proprio(load_chain_cached(b.perception), rng) for _ in range(2)])
    x = torch.as_tensor(rng.random((2, *b.perception.grid_shape)) < 0.2, dtype=torch.float32)
    with torch.no_grad():
        o1, o2 = b.perception(x, x * 0.5, pr), c.perception(x, x * 0.5, pr)
    torch.testing.assert_close(o2.v_body_logit, o1.v_body_logit)
    torch.testing.assert_close(o2.v_tool_logit, o1.v_tool_logit)
