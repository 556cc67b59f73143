"""The training loop on a small reaching world: logging, checkpoint/resume, and that it learns."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from toolaware_core.perception.features import proprio_dim
from toolaware_core.policy.config import P3OConfig
from toolaware_core.policy.observer import PerceptionMemory
from toolaware_core.policy.runner import CHECKPOINT_NAME, train_policy
from toolaware_core.workcell import Workcell

from .reach_world import ReachWorld, TinyPerception, record_steps, record_switch


def _setup(wc: Workcell, n: int = 16) -> tuple[ReachWorld, PerceptionMemory]:
    torch.manual_seed(0)
    world = ReachWorld(wc, n, episode_steps=40)
    perc = PerceptionMemory(TinyPerception(proprio_dim(6), workcell=wc), n, wc.grid_shape, "cpu")
    return world, perc


def _cfg(**kw: object) -> P3OConfig:
    base: dict[str, object] = dict(
        num_envs=16, num_steps=16, num_minibatches=2, num_epochs=2, actor_hidden=(32, 32),
        critic_hidden=(32, 32), save_interval=2, budget_minutes=5.0,
    )  # fmt: skip
    base.update(kw)
    return P3OConfig(**base)  # type: ignore[arg-type]


def test_train_logs_checkpoints_and_resumes(tiny_workcell: Workcell, tmp_path: Path) -> None:
    world, perc = _setup(tiny_workcell)
    seen: list[int] = []
    res = train_policy(world, perc, tiny_workcell, _cfg(), tmp_path, max_iterations=3, show_progress=False,
                       on_iteration=lambda it, s: seen.append(it))  # fmt: skip
    assert res.iterations == 3 and res.env_steps == 3 * 16 * 16 and seen == [1, 2, 3]
    for key in (
        "cost_rate/collision",
        "kappa/tool_violation",
        "train/kl",
        "perf/steps_per_s",
        "reward/position",
    ):
        assert key in res.metrics
    assert (tmp_path / CHECKPOINT_NAME).exists()
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))
    ck = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=False)
    assert ck["iteration"] == 3
    # a "killed" run resumes: two more iterations from iteration 3, same weights at the start
    seen.clear()
    world2, perc2 = _setup(tiny_workcell)
    res2 = train_policy(world2, perc2, tiny_workcell, _cfg(), tmp_path, max_iterations=5, show_progress=False,
                        on_iteration=lambda it, s: seen.append(it))  # fmt: skip
    assert seen == [4, 5] and res2.env_steps == 5 * 16 * 16
    # kappa follows the schedule across the resume: kappa(4) = 1.02 ** 4
    assert res2.metrics["kappa/collision"] == pytest.approx(1.02**4)


def test_progress_lines_are_parseable(
    tiny_workcell: Workcell, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from toolaware_core.jobs.progress import ProgressUpdate, parse_line

    world, perc = _setup(tiny_workcell)
    train_policy(world, perc, tiny_workcell, _cfg(), tmp_path, max_iterations=2, show_progress=False)
    lines = [parse_line(x) for x in capsys.readouterr().out.splitlines()]
    ups = [u for u in lines if isinstance(u, ProgressUpdate)]
    assert len(ups) == 2 and ups[-1].fraction == pytest.approx(1.0)
    assert ups[-1].metrics["policy_iteration"] == 2


@pytest.mark.slow
def test_training_improves_tracking(tiny_workcell: Workcell, tmp_path: Path) -> None:
    world, perc = _setup(tiny_workcell, 32)
    cfg = _cfg(num_envs=32, num_steps=20, imitation_iterations=10, num_epochs=4)
    hist: list[float] = []
    train_policy(world, perc, tiny_workcell, cfg, tmp_path, max_iterations=10, show_progress=False,
                 on_iteration=lambda it, s: hist.append(s["reward/position"]))  # fmt: skip
    # reward = -position error [m]; a near-zero initial policy barely moves, the trained one tracks
    first, last = sum(hist[:3]) / 3, sum(hist[-3:]) / 3
    assert last > first + 0.03, (first, last)


def test_fine_tuning_starts_from_a_policy_section(tiny_workcell: Workcell, tmp_path: Path) -> None:
    """init_section: the weights are the section's at the start, and the iteration / env-step counters
    (hence the kappa schedule) continue from its train record; a section of another shape is refused."""
    from toolaware_core.errors import ToolawareError
    from toolaware_core.policy.bundle_io import policy_section

    world, perc = _setup(tiny_workcell)
    res = train_policy(
        world, perc, tiny_workcell, _cfg(), tmp_path / "a", max_iterations=2, show_progress=False
    )
    sec = policy_section(res.policy, _cfg(), {"iterations": 2, "env_steps": 512})
    start: dict[str, torch.Tensor] = {}

    def grab(it: int, s: dict[str, float]) -> None:
        start.setdefault("it", torch.tensor(it))

    world2, perc2 = _setup(tiny_workcell)
    # zero iterations to run past the section's 2: the returned policy is the section's, unchanged
    same = train_policy(world2, perc2, tiny_workcell, _cfg(), tmp_path / "b", max_iterations=2,
                        show_progress=False, init_section=sec)  # fmt: skip
    for k, v in sec["state_dict"].items():
        torch.testing.assert_close(same.policy.state_dict()[k].cpu(), v)
    world3, perc3 = _setup(tiny_workcell)
    res3 = train_policy(world3, perc3, tiny_workcell, _cfg(), tmp_path / "c", max_iterations=4,
                        show_progress=False, init_section=sec, on_iteration=grab)  # fmt: skip
    assert int(start["it"]) == 3 and res3.iterations == 4 and res3.env_steps == 512 + 2 * 16 * 16
    assert res3.metrics["kappa/collision"] == pytest.approx(1.02**3)
    world4, perc4 = _setup(tiny_workcell)
    with pytest.raises(ToolawareError, match="policy init"):
        train_policy(world4, perc4, tiny_workcell, _cfg(actor_hidden=(16,)), tmp_path / "d", max_iterations=3,
                     show_progress=False, init_section=sec)  # fmt: skip
    # a configuration with one more input (closing speeds) starts from the section with zero weights there
    world5, perc5 = _setup(tiny_workcell)
    wide_cfg = _cfg(policy_inputs=("ik_step", "clearance", "closing"))
    wide = train_policy(world5, perc5, tiny_workcell, wide_cfg, tmp_path / "e", max_iterations=2,
                        show_progress=False, init_section=sec)  # fmt: skip
    assert wide.policy.inputs == ("ik_step", "clearance", "closing")
    assert perc5.closing is not None  # the memory tracked the closing speeds for the new input
    first = wide.policy.state_dict()["ac.actor.0.weight"]
    old_w = sec["state_dict"]["ac.actor.0.weight"]
    n_new = len(world5.chain.capsules) + 1
    torch.testing.assert_close(first[:, : old_w.shape[1]].cpu(), old_w)
    assert first.shape[1] == old_w.shape[1] + n_new and float(first[:, old_w.shape[1] :].abs().max()) == 0.0
    world6, perc6 = _setup(tiny_workcell)
    wide_sec = policy_section(wide.policy, wide_cfg, {"iterations": 2, "env_steps": 512})
    with pytest.raises(ToolawareError, match="subset"):
        train_policy(world6, perc6, tiny_workcell, _cfg(), tmp_path / "f", max_iterations=3,
                     show_progress=False, init_section=wide_sec)  # fmt: skip


@pytest.mark.parametrize("stagger", [True, False])
def test_training_staggers_the_first_episodes(tiny_workcell: Workcell, tmp_path: Path, stagger: bool) -> None:
    """P3OConfig.stagger_episodes: the first episodes end at random ticks instead of all at once."""
    world, perc = _setup(tiny_workcell)
    ends: list[int] = []
    step = world.step

    def counting_step(q_des: torch.Tensor):  # noqa: ANN202
        out = step(q_des)
        ends.append(int(out.dones.sum()))
        return out

    world.step = counting_step  # type: ignore[method-assign]
    train_policy(world, perc, tiny_workcell, _cfg(stagger_episodes=stagger), tmp_path, max_iterations=2,
                 show_progress=False)  # fmt: skip
    # 16 envs, 40-tick episodes, 32 ticks: without the stagger no episode has ended yet
    first = sum(ends[:32])
    if stagger:
        assert 0 < first <= 16 and max(ends[:32]) < 16
    else:
        assert first == 0


def _switch_run(
    wc: Workcell, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, v_of_env: torch.Tensor, sub: str
) -> tuple[
    dict[str, float], list[tuple[torch.Tensor, torch.Tensor]], list[torch.Tensor], dict[str, torch.Tensor]
]:
    """One iteration with ``rollout_switch``, the critic's V replaced by ``v_of_env`` (N,): the last
    scalars, the switch's (V, command) per tick, the world's executed commands, the policy's weights
    before the update."""
    import toolaware_core.policy.runner as runner_mod

    calls = record_switch(monkeypatch, runner_mod)
    monkeypatch.setattr(runner_mod, "critic_value", lambda vb, vt, mode: v_of_env.clone())
    world, perc = _setup(wc)
    stepped = record_steps(world)
    before: dict[str, torch.Tensor] = {}
    cfg = _cfg(rollout_switch=True, imitation_coef=0.0, num_steps=4, desired_kl=0.0)
    seen: list[dict[str, float]] = []

    def first(it: int, s: dict[str, float]) -> None:
        seen.append(dict(s))

    real_update = runner_mod._update

    def update(policy, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        before.update({n: p.detach().clone() for n, p in policy.named_parameters()})
        return real_update(policy, *a, **k)

    monkeypatch.setattr(runner_mod, "_update", update)
    res = train_policy(world, perc, wc, cfg, tmp_path / sub, max_iterations=1, show_progress=False,
                       on_iteration=first)  # fmt: skip
    after = {n: p.detach().clone() for n, p in res.policy.named_parameters()}
    return seen[-1], calls, stepped, {n: before[n] - after[n] for n in before}


def test_rollout_switch_runs_ours_switch_and_trains_the_actor_only_where_it_acted(
    tiny_workcell: Workcell, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``rollout_switch``: every rollout tick executes the critic switch's command, the policy acting
    exactly where V >= the threshold (here half the envs); where it never acts, the update leaves the
    actor (mean and std) as it was and trains only the critics; where it acts everywhere, the actor
    moves."""
    n = 16
    half = (torch.arange(n) % 2 == 0).float()  # V = 1 on even envs, 0 on odd ones
    scalars, calls, stepped, delta = _switch_run(tiny_workcell, tmp_path, monkeypatch, half, "half")
    assert len(calls) == len(stepped) == 4
    for (v, cmd), q_des in zip(calls, stepped, strict=True):
        torch.testing.assert_close(q_des, cmd)  # the world executes the switch's command
        assert torch.equal(v, half)
    assert scalars["train/policy_share"] == pytest.approx(0.5)
    actor = [k for k in delta if k.startswith("ac.actor") or k == "ac.log_std"]
    critic = [k for k in delta if k.startswith("ac.critic")]
    assert actor and critic
    _, _, _, never = _switch_run(tiny_workcell, tmp_path, monkeypatch, torch.zeros(n), "never")
    assert all(float(never[k].abs().max()) == 0.0 for k in actor)
    assert any(float(never[k].abs().max()) > 0.0 for k in critic)
    s_all, _, _, always = _switch_run(tiny_workcell, tmp_path, monkeypatch, torch.ones(n), "always")
    assert s_all["train/policy_share"] == pytest.approx(1.0)
    assert any(float(always[k].abs().max()) > 0.0 for k in actor)


def test_the_update_ignores_what_happened_on_the_ik_ticks(tiny_workcell: Workcell) -> None:
    """The policy terms read only the acted ticks: two rollouts that differ only in the actions and
    advantages of the ticks the IK executed give the same actor after an update."""
    from toolaware_core.policy.p3o import log_prob
    from toolaware_core.policy.runner import _update, make_policy
    from toolaware_core.policy.storage import RolloutStorage

    chain = _setup(tiny_workcell)[0].chain

    cfg = _cfg(num_minibatches=1, num_epochs=1, max_grad_norm=1e9, desired_kl=0.0)
    T, N, nq = 4, 8, 6
    acted = torch.rand(T, N, generator=torch.Generator().manual_seed(3)) < 0.5
    actors = []
    for noise_seed in (1, 2):
        torch.manual_seed(0)
        policy = make_policy(tiny_workcell, chain, 8, proprio_dim(6), cfg)
        opt = torch.optim.Adam(policy.ac.parameters(), lr=1e-3)
        st = RolloutStorage(T, N, policy.obs_dim, nq, 4, "cpu")
        g = torch.Generator().manual_seed(0)
        gn = torch.Generator().manual_seed(noise_seed)
        for t in range(T):
            o = torch.randn(N, policy.obs_dim, generator=g)
            u = torch.randn(N, nq, generator=g)
            other = torch.randn(N, nq, generator=gn)  # differs between the two rollouts
            u = torch.where(acted[t][:, None], u, other)
            with torch.no_grad():
                dist = policy.ac.distribution(o)
                value, cost_values = policy.ac.values(o)
                lp = log_prob(dist, u)
            r = torch.where(acted[t], torch.randn(N, generator=g), torch.randn(N, generator=gn))
            st.add(o, u, lp, dist.mean, dist.stddev, r, torch.rand(N, 4, generator=g), torch.zeros(N),
                   value, cost_values, torch.zeros(N, nq), None, acted[t])  # fmt: skip
        st.compute_returns(torch.zeros(N), torch.zeros(N, 4), cfg.gamma, cfg.lam)
        # the advantages of the IK ticks differ too, through their rewards (GAE runs over every tick);
        # the acted ticks' advantages must match, so give both rollouts the first one's there
        if noise_seed == 1:
            adv, cadv = st.advantages.clone(), st.cost_advantages.clone()
        else:
            st.advantages = torch.where(acted, adv, st.advantages)
            st.cost_advantages = torch.where(acted[..., None], cadv, st.cost_advantages)
        kappa = torch.ones(4)
        _update(
            policy,
            opt,
            st,
            cfg,
            kappa,
            torch.zeros(4),
            torch.zeros(4),
            0.0,
            1e-3,
            torch.Generator().manual_seed(0),
        )
        actors.append(
            {k: v.detach().clone() for k, v in policy.named_parameters() if "actor" in k or "log_std" in k}
        )
    for k in actors[0]:
        torch.testing.assert_close(actors[0][k], actors[1][k], atol=0, rtol=0)


def test_rollout_switch_and_the_rollout_guard_exclude_each_other() -> None:
    from toolaware_core.errors import ToolawareError

    P3OConfig(rollout_switch=True)
    with pytest.raises(ToolawareError, match="rollout_switch"):
        P3OConfig(imitation_target="teacher", rl_loss_weight=0.0, rollout_guard_cost=0.0, rollout_switch=True)
