"""The policy's optional inputs: the nominal IK step and the perceived clearances."""

from __future__ import annotations

import pytest
import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.perception.features import proprio_dim
from toolaware_core.policy.actor_critic import POSE_FEATURES, Policy
from toolaware_core.policy.config import P3OConfig
from toolaware_core.policy.inputs import NominalStep, check_inputs, input_columns, inputs_dim, policy_inputs
from toolaware_core.workcell import Workcell
from toolaware_core.world import BatchedWorld, WorldConfig


def test_check_inputs_orders_and_refuses() -> None:
    assert check_inputs(["clearance", "ik_step"]) == ("ik_step", "clearance")
    assert check_inputs(()) == ()
    with pytest.raises(ToolawareError, match="allowed: any of"):
        check_inputs(["ik_step", "lidar"])
    with pytest.raises(ToolawareError, match="each once"):
        check_inputs(["ik_step", "ik_step"])
    with pytest.raises(Exception, match="policy inputs"):
        P3OConfig(policy_inputs=("depth",))
    assert inputs_dim(("ik_step", "clearance"), 6, 7) == 6 + 3 * 8
    assert inputs_dim(("closing",), 6, 7) == 8
    assert input_columns(("closing", "ik_step"), 6, 7) == {"ik_step": slice(0, 6), "closing": slice(6, 14)}


def test_policy_inputs_by_hand() -> None:
    q = torch.tensor([[0.0, 0.1, 0.2]])
    q_ik = torch.tensor([[0.01, 0.1 - 0.05, 0.2 + 0.002]])
    scale = torch.tensor([0.02, 0.02, 0.004])
    clr = torch.tensor([[0.3, 0.1, -0.01, 0.2]])
    got = policy_inputs(("ik_step", "clearance"), q=q, q_ik=q_ik, action_scale=scale, clearance=clr)
    assert got is not None
    # (q_ik - q) / scale = 0.5, -2.5 (clipped to -1), 0.5; then the clearances as given
    torch.testing.assert_close(got, torch.tensor([[0.5, -1.0, 0.5, 0.3, 0.1, -0.01, 0.2]]))
    assert policy_inputs((), q=q, q_ik=None, action_scale=scale, clearance=None) is None
    with pytest.raises(ToolawareError, match="no nominal IK step"):
        policy_inputs(("ik_step",), q=q, q_ik=None, action_scale=scale, clearance=None)
    with pytest.raises(ToolawareError, match="no perceived clearances"):
        policy_inputs(("clearance",), q=q, q_ik=q_ik, action_scale=scale, clearance=None)
    closing = torch.tensor([[0.4, -0.1]])
    got = policy_inputs(
        ("ik_step", "closing"), q=q, q_ik=q_ik, action_scale=scale, clearance=None, closing=closing
    )
    assert got is not None
    torch.testing.assert_close(got, torch.tensor([[0.5, -1.0, 0.5, 0.4, -0.1]]))
    with pytest.raises(ToolawareError, match="no closing-speed"):
        policy_inputs(("closing",), q=q, q_ik=None, action_scale=scale, clearance=clr)


def test_a_policy_with_new_inputs_acts_as_the_one_it_was_loaded_from() -> None:
    """load_with_fewer_inputs: the old policy's columns land on theirs, the new inputs change nothing
    (zero weights) whatever their values; a policy with inputs the new one lacks is refused."""
    nq, C = 6, 7
    scale = torch.full((nq,), 0.02)
    names_old, names_new = ("ik_step",), ("ik_step", "clearance", "closing")
    torch.manual_seed(0)
    old = Policy(
        8, proprio_dim(nq), scale, (16,), (16,), inputs=names_old, inputs_dim=inputs_dim(names_old, nq, C)
    )
    with torch.no_grad():
        for p in old.parameters():
            p.add_(torch.randn_like(p) * 0.3)
        old.normalizer.update(torch.randn(64, old.obs_dim) * 3.0 + 1.0)
    new = Policy(
        8, proprio_dim(nq), scale, (16,), (16,), inputs=names_new, inputs_dim=inputs_dim(names_new, nq, C)
    )
    new.load_with_fewer_inputs(old.state_dict(), names_old, C)
    g = torch.Generator().manual_seed(1)
    lat, prop = torch.randn(5, 8, generator=g), torch.randn(5, proprio_dim(nq), generator=g)
    ik = torch.randn(5, nq, generator=g)
    cols = input_columns(names_new, nq, C)
    extra = torch.randn(5, new.inputs_dim, generator=g) * 5.0
    extra[:, cols["ik_step"]] = ik
    torch.testing.assert_close(new.act(lat, prop, extra=extra), old.act(lat, prop, extra=ik))
    with torch.no_grad():
        v_new, c_new = new.ac.values(new.obs(lat, prop, extra))
        v_old, c_old = old.ac.values(old.obs(lat, prop, ik))
    torch.testing.assert_close(v_new, v_old)
    torch.testing.assert_close(c_new, c_old)
    with pytest.raises(ToolawareError, match="not a subset"):
        old.load_with_fewer_inputs(new.state_dict(), names_new, C)
    partial = {k: v for k, v in old.state_dict().items() if k != "ac.log_std"}
    with pytest.raises(ToolawareError, match="lacks"):
        new.load_with_fewer_inputs(partial, names_old, C)


def test_policy_observation_with_inputs_and_old_hparams() -> None:
    scale = torch.full((6,), 0.02)
    pol = Policy(8, proprio_dim(6), scale, (16,), (16,), inputs=("ik_step",), inputs_dim=6)
    assert pol.obs_dim == 8 + proprio_dim(6) + POSE_FEATURES + 6
    lat, prop, extra = torch.zeros(2, 8), torch.randn(2, proprio_dim(6)), torch.randn(2, 6)
    raw = pol.raw_obs(lat, prop, extra)
    torch.testing.assert_close(raw[:, -6:], extra)
    with pytest.raises(ToolawareError, match=r"allowed: \(N, 6\)"):
        pol.raw_obs(lat, prop)
    with pytest.raises(ToolawareError, match="allowed"):
        Policy(8, proprio_dim(6), scale, inputs=("ik_step",), inputs_dim=0)
    # a policy section written before the inputs existed has no "inputs" key: the paper's observation
    old = Policy(8, proprio_dim(6), scale, (16,), (16,))
    assert "inputs" not in old.hparams
    again = Policy.from_hparams(dict(old.hparams), scale)
    assert again.inputs == () and again.obs_dim == old.obs_dim
    assert P3OConfig.from_dict({"seed": 1}).policy_inputs == ()


def test_nominal_step_is_the_training_worlds_nominal_controller(tiny_workcell: Workcell) -> None:
    w = BatchedWorld(tiny_workcell, 3, seed=2, config=WorldConfig(target_pool=64))
    step = NominalStep(tiny_workcell, w.chain)
    for _ in range(3):
        want = w.nominal_action()
        got = step(w.q, w.T_base_target)
        torch.testing.assert_close(got, want, atol=1e-6, rtol=0)
        w.step(want)


def test_frozen_nominal_step_equals_the_eager_step(workcell: Workcell) -> None:
    """``NominalStep(freeze=True)`` (the runtime controller's, traced at batch 1) gives the eager step's
    q_des for one robot: random joints and targets, targets half a turn of roll away (the unwound wrist
    roll) and joints at their limits; batches of several robots take the eager step."""
    from toolaware_core.robot import load_chain

    chain = load_chain(workcell)
    step = NominalStep(workcell, chain, freeze=True)
    assert step.frozen is not None
    g = torch.Generator().manual_seed(4)
    lo = torch.as_tensor(chain.q_lower, dtype=torch.float32)
    hi = torch.as_tensor(chain.q_upper, dtype=torch.float32)
    home = torch.as_tensor(chain.q_home, dtype=torch.float32)
    roll = torch.eye(4)
    roll[:2, :2] = torch.tensor([[-1.0, 0.0], [0.0, -1.0]])  # half a turn about the flange z axis
    for k in range(12):
        q = (home + torch.randn(6, generator=g) * 0.6).clamp(lo, hi)[None]
        if k % 4 == 3:
            q[0, -1] = hi[-1]  # the last joint at its limit
        T = step.kin.jacobian(q + torch.randn(6, generator=g) * 0.3)[0]
        if k % 3 == 2:
            T = T @ roll
        torch.testing.assert_close(step(q, T), step.eager(q, T), atol=1e-6, rtol=0)
    q3 = home.repeat(3, 1)
    T3 = step.kin.jacobian(q3 + 0.1)[0]
    torch.testing.assert_close(step(q3, T3), step.eager(q3, T3), atol=0, rtol=0)
