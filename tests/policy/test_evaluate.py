"""The Table II evaluation protocol on the small reaching world (success, collisions, same episodes)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from toolaware_core.perception.features import proprio_dim
from toolaware_core.policy.config import P3OConfig
from toolaware_core.policy.evaluate import EvalConfig, evaluate
from toolaware_core.policy.observer import PerceptionMemory
from toolaware_core.policy.runner import make_policy
from toolaware_core.workcell import Workcell

from .reach_world import ReachWorld, TinyPerception


@pytest.fixture(scope="module")
def short_cell(tiny_workcell: Workcell) -> Workcell:
    return dataclasses.replace(
        tiny_workcell, control=dataclasses.replace(tiny_workcell.control, episode_s=1.0)
    )


def _factory(wc: Workcell, spread: float):  # type: ignore[no-untyped-def]
    def make(n: int, seed: int, mode: float | None) -> ReachWorld:
        w = ReachWorld(wc, n, episode_steps=50, seed=seed, spread=spread)
        w.forced_mode = None if mode is None else torch.tensor(mode)
        return w

    return make


def test_eval_ik_holds_target_random_does_not(short_cell: Workcell) -> None:
    # targets at the home pose, starts within 0.05 rad of it: the nominal IK reaches and stays
    cfg = EvalConfig(episodes=12, max_envs=5, hold_s=0.3)
    res = evaluate(
        _factory(short_cell, 0.0), short_cell, cfg, controllers=("ik_only", "random"), show_progress=False
    )
    assert res["episodes"] == 24 and res["controller"] == "ik_only"
    assert res["protective"]["episodes"] + res["engage"]["episodes"] == 24
    for mode in ("protective", "engage"):
        assert res[mode]["episodes"] >= 4
        assert res[mode]["success"] == pytest.approx(100.0)
        assert res[mode]["collision"] == 0.0
        assert 0.0 < res[mode]["reach_time_s"] < 0.7
        assert res["random"][mode]["success"] == 0.0


def test_eval_policy_keys_and_switch(short_cell: Workcell) -> None:
    cfg = EvalConfig(episodes=6, max_envs=6, hold_s=0.3)
    torch.manual_seed(0)
    model = TinyPerception(proprio_dim(6), workcell=short_cell)
    # critic bias: V ~ 0 -> the switch always takes the IK branch, which reaches the target
    with torch.no_grad():
        model.net.bias[-2:] = -20.0
    world = _factory(short_cell, 0.0)(1, 0, None)
    pcfg = P3OConfig(num_envs=4, num_steps=2, num_minibatches=1, actor_hidden=(16,), critic_hidden=(16,))
    policy = make_policy(short_cell, world.chain, model.latent_dim, proprio_dim(6), pcfg)
    res = evaluate(
        _factory(short_cell, 0.0), short_cell, cfg, policy=policy,
        make_perception=lambda n: PerceptionMemory(model, n, short_cell.grid_shape, "cpu"), show_progress=False,
    )  # fmt: skip
    for ctrl in ("rl_only", "ik_only"):
        for mode in ("protective", "engage"):
            assert set(res[ctrl][mode]) >= {"success", "collision", "tool_violation"}
    assert res["protective"]["ik_branch"] == pytest.approx(100.0)
    assert res["protective"]["success"] == pytest.approx(100.0)
    # the untrained policy alone (near-zero residuals) does not correct the start offset
    assert res["rl_only"]["protective"]["success"] < 100.0


def test_gt_danger_by_hand() -> None:
    from toolaware_core.policy.evaluate import gt_danger

    clear = torch.tensor([0.04, 0.20, 0.20, 0.20, 0.20])
    prev = torch.tensor([0.04, 0.20, 0.30, 0.22, 0.10])
    # closing speeds at dt = 0.02 s: 0, 0, 5 m/s, 1 m/s, -5 m/s (receding)
    # time to contact: -, -, 0.04 s, 0.2 s, -  -> within 0.5 s: env 2 and env 3; env 0 is within 5 cm
    got = gt_danger(clear, prev, 0.02, 0.05, 0.5)
    assert got.tolist() == [True, False, True, True, False]
    assert gt_danger(clear, prev, 0.02, 0.05, 0.1).tolist() == [True, False, True, False, False]


@pytest.mark.parametrize("clearance, ik_share", [(1.0, 100.0), (0.0, 0.0)])
def test_gt_switch_takes_the_ik_branch_only_when_clear(
    short_cell: Workcell, clearance: float, ik_share: float
) -> None:
    cfg = EvalConfig(episodes=4, max_envs=8, hold_s=0.3)
    torch.manual_seed(0)
    model = TinyPerception(proprio_dim(6), workcell=short_cell)
    with torch.no_grad():
        model.net.bias[-2:] = 20.0  # the learned critic says "danger" everywhere: gt_switch must ignore it

    def make(n: int, seed: int, mode: float | None) -> ReachWorld:
        w = _factory(short_cell, 0.0)(n, seed, mode)
        w.clearance = clearance
        return w

    world = make(1, 0, None)
    pcfg = P3OConfig(num_envs=4, num_steps=2, num_minibatches=1, actor_hidden=(16,), critic_hidden=(16,))
    policy = make_policy(short_cell, world.chain, model.latent_dim, proprio_dim(6), pcfg)
    res = evaluate(
        make, short_cell, cfg, policy=policy, controllers=("gt_switch", "ours"),
        make_perception=lambda n: PerceptionMemory(model, n, short_cell.grid_shape, "cpu"), show_progress=False,
    )  # fmt: skip
    for mode in ("protective", "engage"):
        assert res[mode]["ik_branch"] == pytest.approx(ik_share)
        assert res["ours"][mode]["ik_branch"] == 0.0  # the learned critic (V ~ 1) never takes the IK branch
    if clearance == 1.0:
        assert res["protective"]["success"] == pytest.approx(100.0)


def test_unknown_controller_is_refused(short_cell: Workcell) -> None:
    with pytest.raises(ValueError, match="allowed"):
        evaluate(_factory(short_cell, 0.0), short_cell, EvalConfig(episodes=1), controllers=("oracle",))


def test_teacher_with_nothing_near_is_the_nominal_ik(short_cell: Workcell) -> None:
    """The reaching world has no obstacles (every capsule 1 m clear), where the teacher's step is the
    nominal IK step: the same episodes give the same outcomes as ik_only."""
    cfg = EvalConfig(episodes=6, max_envs=6, hold_s=0.3)
    res = evaluate(
        _factory(short_cell, 0.3), short_cell, cfg, controllers=("ik_only", "teacher"), show_progress=False
    )
    for mode in ("protective", "engage"):
        assert res["teacher"][mode] == pytest.approx(res[mode], nan_ok=True)
