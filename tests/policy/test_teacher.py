"""The privileged sampling teacher: its cost by hand, its choices on placed obstacles, distillation."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.perception.features import MODE_ENGAGE, MODE_PROTECTIVE, proprio_dim
from toolaware_core.policy.config import P3OConfig
from toolaware_core.policy.observer import PerceptionMemory
from toolaware_core.policy.runner import imitation_weight, train_policy
from toolaware_core.policy.teacher import (
    SamplingTeacher,
    TeacherConfig,
    body_clearance,
    detour_tracking,
    select_step,
    teacher_costs,
)
from toolaware_core.workcell import Workcell
from toolaware_core.world import BatchedWorld, WorldConfig
from toolaware_core.world.scene import pack_prism

from .reach_world import ReachWorld, TinyPerception, record_steps, record_switch


def test_costs_by_hand() -> None:
    """1 env, 2 candidates, 2 capsules, 1 horizon; d0 = 0.05, weight 2."""
    cfg = TeacherConfig(clearance_m=0.05, clearance_weight=2.0, tool_clearance_m=None)  # one d0 for all
    bound = torch.tensor([0.1, 0.2])
    d_ik = torch.tensor([[0.1, 0.0]])
    step = torch.tensor([[[0.1, 0.0], [0.0, 0.1]]])
    body_now = torch.tensor([[0.03, 0.2]])  # capsule 0 within d0 (may not close in), capsule 1 far
    tool_now = torch.tensor([0.01])
    body = [torch.tensor([[[0.01, 0.04], [0.05, 0.2]]])]  # candidate 0: capsule 0 closes in by 2 cm
    tool = [torch.tensor([[0.0, 0.02]])]
    hits = [torch.tensor([[False, True]])]  # candidate 1 self-collides: every capsule at -d0
    for protective, tool_pen in ((True, (0.01**2, 0.0)), (False, (0.0, 0.0))):
        c = teacher_costs(
            step, d_ik, bound, body_now, tool_now, body, tool, hits, torch.tensor([protective]), cfg
        )
        # candidate 0: tracking 0; capsule 0 ReLU(0.03 - 0.01)^2, capsule 1 ReLU(0.05 - 0.04)^2
        c0 = 2.0 / 0.05**2 * (0.02**2 + 0.01**2 + tool_pen[0])
        # candidate 1: tracking (0.1/0.1)^2 + (0.1/0.2)^2; both capsules at -0.05: (0.03+0.05)^2, (0.05+0.05)^2
        c1 = 1.0 + 0.25 + 2.0 / 0.05**2 * (0.08**2 + 0.1**2 + tool_pen[1])
        torch.testing.assert_close(c, torch.tensor([[c0, c1]]))
    # the tool box with its own d0 (2 cm): ref min(0.02, 0.01) = 0.01; candidate 0 ReLU(0.01 - 0)^2 / 0.02^2
    cfg_t = TeacherConfig(clearance_weight=2.0, tool_clearance_m=0.02)
    c = teacher_costs(step, d_ik, bound, body_now, tool_now, body, tool, hits, torch.tensor([True]), cfg_t)
    c0 = 2.0 * ((0.02**2 + 0.01**2) / 0.05**2 + 0.01**2 / 0.02**2)
    c1 = 1.0 + 0.25 + 2.0 * (0.08**2 + 0.1**2) / 0.05**2
    torch.testing.assert_close(c, torch.tensor([[c0, c1]]))
    # a body d0 of 2 cm for this env (near its target): ref min(0.02, c_now) = 0.02 on both capsules;
    # candidate 0 ReLU(0.02 - 0.01)^2 / 0.02^2; candidate 1 self-collides at -0.02: 2 x (0.04)^2 / 0.02^2
    c = teacher_costs(
        step,
        d_ik,
        bound,
        body_now,
        tool_now,
        body,
        tool,
        hits,
        torch.tensor([False]),
        cfg,
        torch.tensor([0.02]),
    )
    torch.testing.assert_close(
        c, torch.tensor([[2.0 * 0.01**2 / 0.02**2, 1.25 + 2.0 * 2 * 0.04**2 / 0.02**2]])
    )


def test_approach_damper_costs_by_hand() -> None:
    """The velocity-damper rule (approach_tau_s): 1 env, 1 candidate, 2 capsules, horizons 0.1 and 0.3 s,
    tau 0.2 s, floor 2 cm, d0 10 cm, weight 1. Capsule 0 is 6 cm away: at h it may come to
    0.02 + 0.04 exp(-h / 0.2), i.e. 4.4261 cm at 0.1 s and 2.8925 cm at 0.3 s. Capsule 1 is inside the
    floor (1.5 cm): it may not close in at all."""
    cfg = TeacherConfig(
        clearance_m=0.1,
        clearance_weight=1.0,
        approach_tau_s=0.2,
        approach_floor_m=0.02,
        horizons_s=(0.1, 0.3),
    )
    bound = torch.tensor([0.1])
    d_ik = torch.tensor([[0.1]])
    step = d_ik[:, None].clone()  # the nominal step: tracking 0
    body_now = torch.tensor([[0.06, 0.015]])
    tool_now = torch.tensor([0.05])
    body = [torch.tensor([[[0.04, 0.015]]]), torch.tensor([[[0.02, 0.012]]])]
    tool = [torch.tensor([[0.05]]), torch.tensor([[0.05]])]
    hits = [torch.tensor([[False]]), torch.tensor([[False]])]
    c = teacher_costs(step, d_ik, bound, body_now, tool_now, body, tool, hits, torch.tensor([False]), cfg)
    r1 = 0.02 + 0.04 * math.exp(-0.5)  # 0.044261
    r2 = 0.02 + 0.04 * math.exp(-1.5)  # 0.028925
    want = ((r1 - 0.04) ** 2 + (r2 - 0.02) ** 2 + (0.015 - 0.012) ** 2) / 0.1**2
    torch.testing.assert_close(c, torch.tensor([[want]]))
    assert abs(r1 - 0.044261) < 1e-6 and abs(r2 - 0.028925) < 1e-6
    # the strict rule on the same numbers: neither capsule may come closer than it is now
    strict = dataclasses.replace(cfg, approach_tau_s=None)
    c = teacher_costs(step, d_ik, bound, body_now, tool_now, body, tool, hits, torch.tensor([False]), strict)
    want = ((0.06 - 0.04) ** 2 + (0.06 - 0.02) ** 2 + (0.015 - 0.012) ** 2) / 0.1**2
    torch.testing.assert_close(c, torch.tensor([[want]]))
    with pytest.raises(ToolawareError, match="horizon"):
        teacher_costs(
            step, d_ik, bound, body_now, tool_now, body[:1], tool[:1], hits[:1], torch.tensor([False]), cfg
        )


def test_detour_tracking_by_hand() -> None:
    """bound (1, 2), nominal step (0.5, 1.0): |d_ik / bound|^2 = 0.5. Env 0, progress 4 / 0 / 2 / 6 / -20 mm
    (nominal, hold, a sideways step, one with more progress than the nominal, one backing off far):
    0, 0.5 (holding costs what it did), 0.25, 0 and 1.0 (the share of the nominal step's progress is
    clipped to [-1, 1]). Env 1's nominal step makes no progress: the usual distance to the nominal step."""
    bound = torch.tensor([1.0, 2.0])
    d_ik = torch.tensor([[0.5, 1.0], [0.5, 1.0]])
    step = torch.tensor([[[0.5, 1.0], [0.0, 0.0], [0.2, -1.0], [0.6, 0.8], [-0.5, -1.0]]]).expand(2, 5, 2)
    progress = torch.tensor([[0.004, 0.0, 0.002, 0.006, -0.02], [0.0, 0.0, 0.001, -0.001, -0.02]])
    got = detour_tracking(step, d_ik, bound, progress)
    usual = [0.0, 0.5, (0.3**2) + (2.0 / 2) ** 2, 0.1**2 + (0.2 / 2) ** 2, 1.0**2 + (2.0 / 2) ** 2]
    torch.testing.assert_close(got, torch.tensor([[0.0, 0.5, 0.25, 0.0, 1.0], usual]))


def test_target_error_at_against_the_chain(tiny_workcell: Workcell) -> None:
    """The flange's distance to the target at candidate configurations, against the chain's own
    (numpy) forward kinematics."""
    import numpy as np

    w = _world(tiny_workcell)
    g = torch.Generator().manual_seed(3)
    q = w.q[:, None] + 0.3 * torch.randn(3, 2, w.nq, generator=g)
    got = w.target_error_at(q)
    for i in range(3):
        for k in range(2):
            p = w.chain.link_pose(q[i, k].double().numpy(), w.chain.ee_frame)[:3, 3]
            want = float(np.linalg.norm(p - w.T_base_target[i, :3, 3].double().numpy()))
            assert abs(float(got[i, k]) - want) < 1e-5


def test_detour_teacher_goes_on_where_the_strict_one_holds(tiny_workcell: Workcell) -> None:
    """An 8 cm box 8 cm ahead of the flange toward its target (d0 10 cm), one fixed candidate set for
    both teachers: the nominal step's cost (what the guard reads) is the same with and without detour,
    and in this scene, in an env where that step is penalized, the teacher without detour backs off or
    holds while the detour one gets closer to the target by more than 5 mm."""
    w = _world(tiny_workcell)
    w.mode = torch.full((3,), float(MODE_ENGAGE))
    a, b, T_we = w._capsules(w.q)
    p_ee = T_we[:, :3, 3]
    to_target = (w.T_world_base[:3, :3] @ w.T_base_target[:, :3, 3:])[..., 0] + w.T_world_base[:3, 3] - p_ee
    ahead = p_ee[:, :2] + 0.08 * torch.nn.functional.normalize(to_target[:, :2], dim=-1)
    _box_at(w, ahead)
    bound = 0.95 * 0.8 * torch.as_tensor(w.chain.dq_max).float() * w.dt
    base = TeacherConfig(clearance_m=0.1, fixed_candidates=True)
    strict = SamplingTeacher(w, bound, base)
    detour = SamplingTeacher(w, bound, dataclasses.replace(base, detour=True))
    q_s, c_s = strict.act_and_nominal_cost(w.q, w.mode)
    q_d, c_d = detour.act_and_nominal_cost(w.q, w.mode)
    torch.testing.assert_close(c_s, c_d)
    blocked = c_s > 0
    assert bool(blocked.any())
    e_now = w.target_error_at(w.q[:, None])[:, 0]
    e_s = w.target_error_at(q_s[:, None])[:, 0]
    e_d = w.target_error_at(q_d[:, None])[:, 0]
    # somewhere the teacher without detour backs off or holds while the detour teacher gets closer
    assert bool((blocked & (e_s >= e_now - 1e-6) & (e_d < e_now - 0.005)).any()), (e_now, e_s, e_d)
    assert bool(((q_d - w.q).abs() <= bound + 1e-6).all())


def test_body_clearance_near_the_target_by_hand() -> None:
    cfg = TeacherConfig(clearance_m=0.1, near_target_m=0.15, clearance_near_m=0.03)
    got = body_clearance(torch.tensor([0.0, 0.075, 0.15, 0.3]), cfg)
    torch.testing.assert_close(got, torch.tensor([0.03, 0.065, 0.1, 0.1]))
    torch.testing.assert_close(
        body_clearance(torch.tensor([0.0]), TeacherConfig(clearance_m=0.1)), torch.tensor([0.1])
    )
    with pytest.raises(ToolawareError, match="near_target_m"):
        TeacherConfig(near_target_m=0.0)
    with pytest.raises(ToolawareError, match="clearance_near_m"):
        TeacherConfig(clearance_m=0.05, near_target_m=0.1, clearance_near_m=0.06)
    TeacherConfig(clearance_m=0.02)  # without near_target_m the near d0 is not checked against it


def test_config_is_checked() -> None:
    for kw in ({"candidates": 1}, {"horizons_s": ()}, {"horizons_s": (0.1, -1.0)}, {"clearance_m": 0.0},
               {"noise": -1.0}, {"robot_horizon_s": float("nan")}, {"tool_clearance_m": 0.0},
               {"softmin_temperature": 0.0}, {"approach_tau_s": 0.0},
               {"approach_tau_s": 0.3, "approach_floor_m": 0.05}, {"approach_tau_s": 0.3, "approach_floor_m": -0.01}):  # fmt: skip
        with pytest.raises(ToolawareError, match="teacher"):
            TeacherConfig(**kw)  # type: ignore[arg-type]
    with pytest.raises(ToolawareError, match="imitation_target"):
        P3OConfig(imitation_target="expert")
    cfg = P3OConfig(
        imitation_target="teacher",
        teacher=TeacherConfig(candidates=8, horizons_s=(0.1, 0.2), approach_tau_s=0.3, approach_floor_m=0.01),
    )
    assert P3OConfig.from_dict(cfg.to_dict()) == cfg  # the nested teacher survives a checkpoint


def test_select_step_by_hand() -> None:
    """argmin without a temperature; with T the softmin weights exp(-(c - c_min) / T) / sum, by hand;
    a tiny T gives the argmin, a huge one the plain mean; the nominal step when it is the cheapest."""
    step = torch.tensor([[[3.0, 3.0], [1.0, 0.0], [0.0, 2.0], [-1.0, -1.0]]])  # (1, 4, 2)
    cost = torch.tensor([[9.0, 1.0, 2.0, 1.0 + math.log(4.0)]])  # candidate 0, the nominal, is not best
    torch.testing.assert_close(select_step(step, cost, None), step[:, 1])
    w = torch.tensor([math.exp(-8.0), 1.0, math.exp(-1.0), 0.25])  # T = 1: exp(-(c - 1))
    w = w / w.sum()
    torch.testing.assert_close(select_step(step, cost, 1.0), (w[:, None] * step[0]).sum(0)[None])
    torch.testing.assert_close(select_step(step, cost, 1e-4), step[:, 1])
    torch.testing.assert_close(select_step(step, cost, 1e6), step.mean(1), atol=1e-5, rtol=0)
    cost[0, 0] = 0.5  # the nominal step is the cheapest: taken exactly
    torch.testing.assert_close(select_step(step, cost, 1e6), step[:, 0])


def _world(wc: Workcell) -> BatchedWorld:
    w = BatchedWorld(wc, 3, seed=1, config=WorldConfig(target_pool=64))
    w.reset(seed=1)
    return w


def _box_at(w: BatchedWorld, xy: torch.Tensor) -> None:
    """One 8 cm box obstacle per env centred at xy (N, 2), 1 m tall; the others off."""
    N = w.num_envs
    one = torch.ones(N, 1)
    box = pack_prism(xy[:, :1], xy[:, 1:], 0 * one, 0.04 * one, 0.04 * one, 0 * one, 0.5 * one, 0.5 * one)
    w.obst = torch.cat([box, torch.zeros(N, w.K - 1, box.shape[-1])], 1)
    w.obst_on = torch.zeros(N, w.K, dtype=torch.bool)
    w.obst_on[:, 0] = True
    w.obst_vel = torch.zeros(N, w.K, 2)


def test_clearances_at_against_the_current_pose(tiny_workcell: Workcell) -> None:
    """At the current pose and ahead_s = 0 the body clearance's minimum without fixtures is
    world.clearances(); ahead_s moves the obstacles along their velocity (a shifted box gives the same
    numbers as the moving one ahead)."""
    w = _world(tiny_workcell)
    a, b, _ = w._capsules(w.q)
    mid = (a[:, 3] + b[:, 3]) / 2
    _box_at(w, mid[:, :2] + torch.tensor([0.15, 0.0]))
    body, tool, hit = w.clearances_at(w.q[:, None])
    assert body.shape == (3, 1, w.cap_r.shape[0]) and tool.shape == (3, 1) and hit.shape == (3, 1)
    ref_body, ref_tool = w.clearances()
    obst_only = w.fixture_mask.clone()
    w.fixture_mask = torch.zeros_like(obst_only)
    body_o, tool_o, _ = w.clearances_at(w.q[:, None])
    w.fixture_mask = obst_only
    torch.testing.assert_close(body_o[:, 0].amin(-1), ref_body)
    torch.testing.assert_close(tool_o[:, 0], ref_tool - w.res / 2)
    assert bool((body <= body_o + 1e-6).all())  # the fixtures only add pairs
    w.obst_vel[:, 0] = torch.tensor([-0.2, 0.0])
    moving, _, _ = w.clearances_at(w.q[:, None], ahead_s=0.5)
    per_candidate, _, _ = w.clearances_at(w.q[:, None].expand(-1, 2, -1), ahead_s=torch.tensor([0.0, 0.5]))
    torch.testing.assert_close(per_candidate[:, 1:], moving)  # one time per candidate
    torch.testing.assert_close(per_candidate[:, :1], w.clearances_at(w.q[:, None])[0])
    with pytest.raises(ToolawareError, match="ahead_s"):
        w.clearances_at(w.q[:, None], ahead_s=torch.tensor([0.0, 0.5]))  # one time per candidate
    _box_at(w, mid[:, :2] + torch.tensor([0.05, 0.0]))
    shifted, _, _ = w.clearances_at(w.q[:, None])
    torch.testing.assert_close(moving, shifted)
    w.K, w.obst, w.obst_on, w.obst_vel = 0, w.obst[:, :0], w.obst_on[:, :0], w.obst_vel[:, :0]  # no slots
    torch.testing.assert_close(
        w.clearances_at(w.q[:, None].expand(-1, 2, -1), ahead_s=torch.tensor([0.0, 0.5]))[0][:, 1:],
        w.clearances_at(w.q[:, None])[0],
    )


@pytest.mark.parametrize("temperature", [None, 0.3])
def test_teacher_keeps_the_nominal_step_when_nothing_is_near(
    tiny_workcell: Workcell, temperature: float | None
) -> None:
    w = _world(tiny_workcell)
    w.obst_on = torch.zeros_like(w.obst_on)
    bound = 0.95 * 0.8 * torch.as_tensor(w.chain.dq_max).float() * w.dt
    t = SamplingTeacher(w, bound, TeacherConfig(candidates=16, softmin_temperature=temperature))
    w.mode = torch.full((3,), float(MODE_ENGAGE))
    q_ik = w.nominal_action()
    d_ik = torch.maximum(torch.minimum(q_ik - w.q, bound), -bound)
    torch.testing.assert_close(t.act(w.q, w.mode), w.q + d_ik)
    # with a near-target d0 and nothing near, the same step; without the target error, a clear error
    near = SamplingTeacher(
        w, bound, TeacherConfig(candidates=16, softmin_temperature=temperature, near_target_m=0.1)
    )
    torch.testing.assert_close(near.act(w.q, w.mode, target_error=torch.tensor([0.0, 0.05, 0.5])), w.q + d_ik)
    with pytest.raises(ToolawareError, match="target error"):
        near.act(w.q, w.mode)


def test_teacher_backs_off_from_an_approaching_obstacle(tiny_workcell: Workcell) -> None:
    """A box 10 cm from the forearm moving toward it at 0.2 m/s: the teacher's step leaves the
    forearm at least as clear 0.16 s ahead as the nominal step does, and clearer where the nominal step
    closes in."""
    w = _world(tiny_workcell)
    a, b, _ = w._capsules(w.q)
    mid = (a[:, 3] + b[:, 3]) / 2
    _box_at(w, mid[:, :2] + torch.tensor([0.0, 0.10 + 0.04]))
    w.obst_vel[:, 0] = torch.tensor([0.0, -0.2])
    w.mode = torch.full((3,), float(MODE_PROTECTIVE))
    bound = 0.95 * 0.8 * torch.as_tensor(w.chain.dq_max).float() * w.dt
    t = SamplingTeacher(w, bound, TeacherConfig())
    q_ik = w.q + torch.maximum(torch.minimum(w.nominal_action() - w.q, bound), -bound)
    q_t = t.act(w.q, w.mode)
    ticks = 0.1 / w.dt  # the teacher's robot horizon

    def clear_ahead(q_next: torch.Tensor) -> torch.Tensor:
        q_far = w.q + (q_next - w.q) * ticks
        body, _, _ = w.clearances_at(q_far[:, None], ahead_s=0.16)
        return body[:, 0, 3]  # the forearm

    c_t, c_ik = clear_ahead(q_t), clear_ahead(q_ik)
    assert bool((c_t >= c_ik - 1e-4).all()) and bool((c_t > c_ik + 0.005).any()), (c_t, c_ik)
    assert bool(((q_t - w.q).abs() <= bound + 1e-6).all())  # within the action bound


def test_fixed_candidates_make_the_teacher_a_function_of_the_state(tiny_workcell: Workcell) -> None:
    """With ``fixed_candidates`` two calls on the same state give the same step; with fresh noise the
    candidates, and so the evasive step, change from call to call."""
    w = _world(tiny_workcell)
    a, b, _ = w._capsules(w.q)
    mid = (a[:, 3] + b[:, 3]) / 2
    _box_at(w, mid[:, :2] + torch.tensor([0.0, 0.10 + 0.04]))
    w.obst_vel[:, 0] = torch.tensor([0.0, -0.2])
    bound = 0.95 * 0.8 * torch.as_tensor(w.chain.dq_max).float() * w.dt
    fixed = SamplingTeacher(w, bound, TeacherConfig(fixed_candidates=True))
    torch.testing.assert_close(fixed.act(w.q, w.mode), fixed.act(w.q, w.mode), atol=0, rtol=0)
    d_ik = torch.maximum(torch.minimum(w.nominal_action() - w.q, bound), -bound)
    torch.testing.assert_close(fixed.candidates(d_ik), fixed.candidates(d_ik), atol=0, rtol=0)
    fresh = SamplingTeacher(w, bound, TeacherConfig())
    assert not torch.equal(fresh.candidates(d_ik), fresh.candidates(d_ik))


def test_imitation_weight_schedule() -> None:
    cfg = P3OConfig(imitation_coef=2.0, imitation_iterations=10)
    assert [imitation_weight(i, cfg) for i in (0, 5, 10, 400)] == [2.0, 1.0, 0.0, 0.0]
    pure = P3OConfig(imitation_coef=2.0, imitation_iterations=10, rl_loss_weight=0.0)
    assert imitation_weight(400, pure) == 2.0  # distillation holds the weight (also after --init-from)


def test_distillation_imitates_the_teacher(tiny_workcell: Workcell, tmp_path: Path) -> None:
    """Pure distillation (rl_loss_weight 0) toward the teacher on a world with nothing near, where the
    teacher's action is the nominal IK step: the imitation error falls well below its start, and no tick
    counts as a departure from the IK step (so the evasion weight changes nothing here)."""
    torch.manual_seed(0)
    world = ReachWorld(tiny_workcell, 32, episode_steps=40)
    perc = PerceptionMemory(
        TinyPerception(proprio_dim(6), workcell=tiny_workcell), 32, tiny_workcell.grid_shape, "cpu"
    )
    cfg = P3OConfig(
        num_envs=32, num_steps=16, num_minibatches=2, num_epochs=4, actor_hidden=(32, 32), critic_hidden=(32, 32),
        save_interval=100, budget_minutes=5.0, imitation_target="teacher", rl_loss_weight=0.0,
        teacher=TeacherConfig(candidates=4, horizons_s=(0.1,)), learning_rate=1e-3, desired_kl=0.0,
        imitation_evasion_weight=10.0,
    )  # fmt: skip
    hist: list[float] = []
    departed: list[float] = []

    def record(it: int, s: dict[str, float]) -> None:
        hist.append(s["train/imitation"])
        departed.append(s["train/teacher_departure_share"])

    train_policy(world, perc, tiny_workcell, cfg, tmp_path, max_iterations=12, show_progress=False,
                 on_iteration=record)  # fmt: skip
    assert math.isfinite(hist[-1]) and hist[-1] < 0.5 * hist[0], hist
    assert departed == [0.0] * 12


def test_nominal_cost_flags_the_nominal_step_closing_in(tiny_workcell: Workcell) -> None:
    """``nominal_cost`` is 0 with nothing near. With a box closing in on the forearm it is > 0 exactly where
    the nominal step, extrapolated to some horizon, leaves a capsule closer than min(d0, its clearance
    now) (checked here with ``clearances_at`` directly), and it equals candidate 0's cost among the K."""
    w = _world(tiny_workcell)
    bound = 0.95 * 0.8 * torch.as_tensor(w.chain.dq_max).float() * w.dt
    cfg = TeacherConfig(candidates=8, tool_clearance_m=None)
    t = SamplingTeacher(w, bound, cfg)
    w.mode = torch.full((3,), float(MODE_ENGAGE))
    w.obst_on = torch.zeros_like(w.obst_on)
    w.fixture_mask = torch.zeros_like(w.fixture_mask)  # the table alone could be near a low link
    assert bool((t.nominal_cost(w.q, w.mode) == 0).all())
    a, b, _ = w._capsules(w.q)
    mid = (a[:, 3] + b[:, 3]) / 2
    _box_at(w, mid[:, :2] + torch.tensor([[0.0, 0.09 + 0.04], [0.0, 0.30 + 0.04], [0.0, 0.05 + 0.04]]))
    w.obst_vel[:, 0] = torch.tensor([0.0, -0.2])
    cost = t.nominal_cost(w.q, w.mode)
    d_ik = torch.maximum(torch.minimum(w.nominal_action() - w.q, bound), -bound)
    now, _, _ = w.clearances_at(w.q[:, None])
    fires = torch.zeros(3, dtype=torch.bool)
    for h in cfg.horizons_s:
        q_h = w.q + d_ik * min(h, cfg.robot_horizon_s) / w.dt
        c, _, hit = w.clearances_at(q_h[:, None], ahead_s=h)
        fires |= (c[:, 0] < torch.minimum(now[:, 0], torch.tensor(cfg.clearance_m)) - 1e-7).any(-1) | hit[
            :, 0
        ]
    assert bool(fires[0]) and not bool(fires[1]) and bool(fires[2])
    assert ((cost > 0) == fires).all(), (cost, fires)
    cand = t.candidates(d_ik)
    torch.testing.assert_close(cost, t.costs(w.q, w.mode, cand, d_ik)[:, 0])
    torch.testing.assert_close(cost, t.act_and_nominal_cost(w.q, w.mode)[1])


def test_rollout_guard_runs_the_ik_branch_where_the_nominal_step_is_safe(
    tiny_workcell: Workcell, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``rollout_guard_cost``: every rollout tick executes the switch's command, with the IK branch exactly
    where the teacher's nominal-step cost is at most the guard (a cost no step exceeds: IK on every tick,
    guarded share 0; cost 0: the branch follows the cost). Outside teacher distillation it is refused."""
    import toolaware_core.policy.runner as runner_mod

    calls = record_switch(monkeypatch, runner_mod)  # (v given to the switch, its command)

    def run(guard: float, sub: str) -> tuple[dict[str, float], list[torch.Tensor], list[torch.Tensor]]:
        calls.clear()
        world = BatchedWorld(tiny_workcell, 8, seed=2, config=WorldConfig(target_pool=64, labels=False))
        stepped = record_steps(world)
        costs: list[torch.Tensor] = []
        perc = PerceptionMemory(
            TinyPerception(proprio_dim(6), workcell=tiny_workcell), 8, tiny_workcell.grid_shape, "cpu"
        )
        teacher_cfg = TeacherConfig(candidates=4, horizons_s=(0.1,), clearance_m=0.3)
        real_act = SamplingTeacher.act_and_nominal_cost

        def cost_spy(self: SamplingTeacher, *a: object, **k: object) -> tuple[torch.Tensor, torch.Tensor]:
            q_des, c = real_act(self, *a, **k)  # type: ignore[arg-type]
            costs.append(c.clone())
            return q_des, c

        monkeypatch.setattr(SamplingTeacher, "act_and_nominal_cost", cost_spy)
        cfg = P3OConfig(
            num_envs=8, num_steps=4, num_minibatches=1, num_epochs=1, actor_hidden=(16,),
            critic_hidden=(16,), save_interval=100, imitation_target="teacher", rl_loss_weight=0.0,
            desired_kl=0.0, teacher=teacher_cfg, rollout_guard_cost=guard,
        )  # fmt: skip
        seen: list[dict[str, float]] = []
        train_policy(world, perc, tiny_workcell, cfg, tmp_path / sub, max_iterations=1, show_progress=False,
                     on_iteration=lambda it, s: seen.append(dict(s)))  # fmt: skip
        return seen[-1], stepped, costs

    for guard in (1e9, 0.0):
        scalars, stepped, costs = run(guard, str(guard))
        assert len(calls) == len(stepped) == len(costs) == 4  # one switch command per rollout tick
        share = 0.0
        for (v, cmd), q_des, c in zip(calls, stepped, costs, strict=True):
            torch.testing.assert_close(q_des, cmd)  # the world executes the switch's command
            assert torch.equal(v, (c > guard).float())  # the policy acts exactly where the guard fires
            share += float(v.sum())
        assert scalars["train/guarded_share"] == pytest.approx(share / 32)
        assert (share == 0.0) if guard > 1 else (0.0 < share < 32.0)  # both branches ran with cost 0
    with pytest.raises(ToolawareError, match="rollout_guard_cost"):
        P3OConfig(rollout_guard_cost=0.0)  # P3O with rl terms: the executed actions must be the policy's
    with pytest.raises(ToolawareError, match="rollout_guard_cost"):
        P3OConfig(imitation_target="teacher", rl_loss_weight=0.0, rollout_guard_cost=-1.0)
