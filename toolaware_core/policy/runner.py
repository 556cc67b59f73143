"""The P3O training loop on the batched world (CPU or CUDA), with checkpoints and resume.

Read top to bottom: build (policy, optimizer, storage) -> maybe resume -> for each iteration: a rollout
of ``num_steps`` ticks in ``num_envs`` worlds (frozen perception -> policy -> ``q_des = q + a`` ->
world step), GAE for the reward and each cost, ``num_epochs`` x ``num_minibatches`` P3O updates, then
TensorBoard scalars, a ``PROGRESS`` line and, every ``save_interval`` iterations, a checkpoint that a
killed run resumes from (the world restarts from a fresh reset; the networks, normalizer, optimizer,
learning rate, kappa schedule and counters continue).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from tqdm import tqdm

from toolaware_core.errors import ToolawareError
from toolaware_core.jobs.progress import emit_progress
from toolaware_core.policy.actor_critic import Policy
from toolaware_core.policy.config import COST_NAMES, P3OConfig
from toolaware_core.policy.inputs import CLOSING_TAU_S, check_inputs, inputs_dim, policy_inputs
from toolaware_core.policy.observer import Perceived, PerceptionMemory
from toolaware_core.policy.p3o import (
    P3OLossTerms,
    gaussian_kl,
    imitation_loss,
    kappa_schedule,
    log_prob,
    p3o_policy_loss,
    teacher_departure,
)
from toolaware_core.policy.perceived_scene import PerceivedScene, PerceivedSceneConfig
from toolaware_core.policy.storage import RolloutStorage
from toolaware_core.policy.switch import critic_value, switch_command
from toolaware_core.policy.teacher import SamplingTeacher
from toolaware_core.workcell.schema import Workcell

CHECKPOINT_NAME = "policy_ckpt.pt"
"""File name of the resumable checkpoint inside the run directory."""


class WorldLike(Protocol):
    """The part of ``toolaware_core.world.BatchedWorld`` that training uses (docs/interfaces.md)."""

    num_envs: int
    chain: Any
    kin: Any

    def reset(self, seed: int | None = None) -> Any:
        """First observations (WorldObs)."""
        ...

    def step(self, q_des: torch.Tensor) -> Any:
        """Advance one control tick (StepOutput)."""
        ...

    def nominal_action(self) -> torch.Tensor:
        """q_des (N, nq) of the nominal differential IK."""
        ...

    def stagger_time_limits(self, generator: torch.Generator | None = None) -> None:
        """Cut the current episodes to random lengths (``P3OConfig.stagger_episodes``)."""
        ...


def action_scale_for(workcell: Workcell, dq_max: torch.Tensor, cfg: P3OConfig) -> torch.Tensor:
    """Residual bound per joint (nq,) [rad per tick] = action_scale * joint_speed_fraction * dq_max * dt."""
    return cfg.action_scale * workcell.limits.joint_speed_fraction * dq_max.float() * workcell.dt


def make_policy(workcell: Workcell, chain: Any, latent_dim: int, proprio_dim: int, cfg: P3OConfig) -> Policy:
    """A fresh policy for a workcell's robot (chain: KinematicChain)."""
    scale = action_scale_for(workcell, torch.as_tensor(chain.dq_max), cfg)
    names = check_inputs(cfg.policy_inputs)
    return Policy(
        latent_dim, proprio_dim, scale, cfg.actor_hidden, cfg.critic_hidden, cfg.init_std,
        inputs=names, inputs_dim=inputs_dim(names, chain.nq, len(chain.capsules)),
    )  # fmt: skip


@dataclass
class TrainResult:
    """What :func:`train_policy` returns."""

    policy: Policy
    """The trained policy (on the training device)."""
    iterations: int
    """Total iterations done (including earlier, resumed ones)."""
    env_steps: int
    """Total environment transitions collected (T * N per iteration)."""
    wall_s: float
    """Seconds spent in this call."""
    metrics: dict[str, float] = field(default_factory=dict)
    """Last iteration's logged scalars."""


def imitation_weight(iteration: int, cfg: P3OConfig) -> float:
    """Weight of the imitation term at an iteration: ``imitation_coef`` decayed linearly to 0 over
    ``imitation_iterations``, or held at ``imitation_coef`` in pure distillation (``rl_loss_weight == 0``)."""
    if cfg.rl_loss_weight == 0:
        return cfg.imitation_coef
    return cfg.imitation_coef * max(0.0, 1.0 - iteration / max(1, cfg.imitation_iterations))


def _save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)  # atomic: a kill never leaves a half-written checkpoint


def train_policy(
    world: WorldLike,
    perception: PerceptionMemory,
    workcell: Workcell,
    cfg: P3OConfig,
    run_dir: Path | str,
    *,
    device: torch.device | str = "cpu",
    resume: bool = True,
    max_iterations: int | None = None,
    show_progress: bool = True,
    on_iteration: Callable[[int, dict[str, float]], None] | None = None,
    progress_span: tuple[float, float] = (0.0, 1.0),
    init_section: dict[str, Any] | None = None,
) -> TrainResult:
    """Train the evasion policy with P3O; returns the policy and counters.

    Args:
        world: the batched world (``cfg.num_envs`` envs on ``device``).
        perception: the frozen perception model with its memory.
        workcell: the cell (limits, dt).
        cfg: hyperparameters.
        run_dir: where the checkpoint and TensorBoard logs go (``run_dir/tb``).
        device: training device.
        resume: continue from ``run_dir/policy_ckpt.pt`` if it exists.
        max_iterations: total iterations to reach (default ``cfg.max_iterations``); the time budget
            ``cfg.budget_minutes`` may end the call earlier.
        show_progress: tqdm bar on stderr.
        on_iteration: called after each iteration with (iteration, scalars).
        progress_span: the share of a whole job this phase covers, for ``PROGRESS`` lines.
        init_section: a bundle's policy section to start from when there is no checkpoint to resume
            (fine-tuning, e.g. on other scenes): its weights and normalizer are loaded and the iteration
            and env-step counters continue from its ``train`` record, so the kappa and imitation
            schedules go on where it stopped (``max_iterations`` counts from 0 as with resume).

    Raises:
        ToolawareError: ``init_section`` was made for another network shape.
    """
    device = torch.device(device)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = run_dir / CHECKPOINT_NAME
    total_iters = int(max_iterations if max_iterations is not None else cfg.max_iterations)
    budget_s = cfg.budget_minutes * 60.0
    t_start = time.perf_counter()
    torch.manual_seed(cfg.seed)

    obs = world.reset(seed=cfg.seed)
    if cfg.stagger_episodes:
        world.stagger_time_limits()
    N, nq = obs.q.shape
    if N != cfg.num_envs:
        raise ToolawareError(f"world has {N} envs but the config says num_envs={cfg.num_envs}")
    policy = make_policy(workcell, world.chain, perception.latent_dim, obs.proprio.shape[1], cfg).to(device)
    optimizer = torch.optim.Adam(policy.ac.parameters(), lr=cfg.learning_rate)
    lr = cfg.learning_rate
    start_iter, env_steps = 0, 0
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        policy.load_state_dict(ck["policy"])
        optimizer.load_state_dict(ck["optimizer"])
        start_iter, env_steps, lr = int(ck["iteration"]), int(ck["env_steps"]), float(ck["lr"])
        for g in optimizer.param_groups:
            g["lr"] = lr
    elif init_section is not None:

        def plain(d: dict[str, Any]) -> dict[str, Any]:
            return {k: list(v) if isinstance(v, (list, tuple)) else v for k, v in d.items()}

        want, got = plain(dict(policy.hparams)), plain(dict(init_section.get("hparams", {})))
        sizes = [k for k in want if k not in ("inputs", "inputs_dim")]
        got_inputs = tuple(got.get("inputs", ()))
        if {k: got.get(k) for k in sizes} != {k: want[k] for k in sizes} or not set(got_inputs) <= set(
            policy.inputs
        ):
            raise ToolawareError(
                f"policy init: the bundle's policy has hparams {got}; allowed: {want} "
                "(same latent, proprio and hidden sizes as this configuration, inputs a subset of its own)"
            )
        if got_inputs == policy.inputs:
            policy.load_state_dict(init_section["state_dict"])
        else:  # new inputs start with zero weights: the policy acts as the bundle's until trained
            policy.load_with_fewer_inputs(init_section["state_dict"], got_inputs, len(world.chain.capsules))
        train = init_section.get("train", {})
        start_iter, env_steps = int(train.get("iterations", 0)), int(train.get("env_steps", 0))
    q_lower = torch.as_tensor(world.chain.q_lower, dtype=torch.float32, device=device)
    q_upper = torch.as_tensor(world.chain.q_upper, dtype=torch.float32, device=device)
    scene = (
        PerceivedScene.for_perception(
            world, perception.model, workcell, PerceivedSceneConfig(closing_tau_s=cfg.teacher.closing_tau_s)
        )
        if cfg.imitation_target == "teacher" and cfg.teacher.scene == "perceived"
        else None
    )
    teacher = (
        SamplingTeacher(scene or world, policy.action_scale, cfg.teacher)
        if cfg.imitation_target == "teacher"
        else None
    )
    if cfg.rollout_guard_cost is not None:  # the guarded switch executes the rollouts (P3OConfig)
        assert teacher is not None  # checked by P3OConfig
    if cfg.rollout_guard_cost is not None or cfg.rollout_switch:  # a switch executes the rollouts
        dq_max = torch.as_tensor(world.chain.dq_max, dtype=torch.float32, device=device)
        max_joint_step = workcell.limits.joint_speed_fraction * dq_max * workcell.dt
        max_ee_step = workcell.limits.ee_speed * workcell.dt
    storage = RolloutStorage(cfg.num_steps, N, policy.obs_dim, nq, len(COST_NAMES), device)
    cost_limits_j = torch.tensor(cfg.cost_limits, device=device) / (
        1.0 - cfg.gamma
    )  # d_i = rate_i / (1 - gamma)
    gen = torch.Generator().manual_seed(cfg.seed + start_iter)
    writer = _summary_writer(run_dir / "tb")

    perception.reset()
    need_clearance = "clearance" in policy.inputs
    if "closing" in policy.inputs:
        perception.track_closing(workcell.workspace.resolution, workcell.dt, CLOSING_TAU_S)
    feat = perception.observe_world(obs, clearance=need_clearance)
    ep_return = torch.zeros(N, device=device)
    ep_len = torch.zeros(N, device=device)
    # The bar counts iterations when they bound the run, else seconds of the time budget.
    by_time = (total_iters - start_iter) * 0.5 > budget_s  # more iterations than could run at 2 it/s
    bar = tqdm(
        total=round(budget_s) if by_time else max(0, total_iters - start_iter),
        desc="policy (P3O)",
        disable=not show_progress,
        unit="s" if by_time else "it",
    )
    it = start_iter
    scalars: dict[str, float] = {}
    fresh = torch.ones(N, dtype=torch.bool, device=device)  # envs whose episode begins this tick
    while it < total_iters:
        t_iter = time.perf_counter()
        kappa = kappa_schedule(it, cfg).to(device)
        w_imitation = imitation_weight(it, cfg)
        sums: dict[str, torch.Tensor] = {}
        fin = torch.zeros(3, device=device)  # finished episodes: sum of returns, sum of lengths, count
        departures = torch.zeros((), device=device)  # ticks where the teacher left the IK step
        guarded = torch.zeros((), device=device)  # ticks the guarded switch gave to the student
        acted_ticks = torch.zeros((), device=device)  # ticks the critic switch gave to the policy
        # ---------------- rollout: buffers (num_steps, num_envs, ...) ----------------
        storage.clear()
        with torch.no_grad():
            for _t in range(cfg.num_steps):
                q_ik = world.nominal_action()
                extra = policy_inputs(policy.inputs, q=obs.q, q_ik=q_ik, action_scale=policy.action_scale,
                                      clearance=feat.clearance, closing=feat.closing)  # fmt: skip
                raw = policy.raw_obs(feat.latent, obs.proprio, extra)
                policy.normalizer.update(raw)
                o = policy.normalizer(raw)
                dist = policy.ac.distribution(o)
                u = dist.sample()
                value, cost_values = policy.ac.values(o)
                if scene is not None:
                    scene.update(feat.occupancy, obs.proprio, reset=fresh, near_points=obs.near_points)
                if teacher is not None:
                    pe = (obs.T_base_ee[:, :3, 3] - obs.T_base_target[:, :3, 3]).norm(dim=-1)
                    q_nominal, nominal_cost = teacher.act_and_nominal_cost(
                        obs.q, obs.mode, q_ik, target_error=pe
                    )
                else:
                    q_nominal = q_ik
                u_nominal = ((q_nominal - obs.q) / policy.action_scale).clamp(-1.0, 1.0)
                imitation_w = None
                if teacher is not None:
                    u_ik = ((q_ik - obs.q) / policy.action_scale).clamp(-1.0, 1.0)
                    departed = teacher_departure(u_nominal, u_ik)
                    departures += departed.sum()
                    imitation_w = 1.0 + cfg.imitation_evasion_weight * departed.float()
                residual = policy.to_residual(u)
                q_des = torch.minimum(torch.maximum(obs.q + residual, q_lower), q_upper)
                acted = None
                if cfg.rollout_switch:  # ours: the critic decides who acts (P3OConfig.rollout_switch)
                    v_crit = critic_value(feat.v_body, feat.v_tool, obs.mode)
                    q_des, use_ik = switch_command(
                        world.kin, obs.q, residual, obs.T_base_target, v_crit, cfg.switch_threshold,
                        q_lower, q_upper, max_joint_step, max_ee_step, cfg.ik_iterations,
                    )  # fmt: skip
                    acted = ~use_ik
                    acted_ticks += acted.sum()
                if cfg.rollout_guard_cost is not None:
                    unsafe = nominal_cost > cfg.rollout_guard_cost  # the teacher's own cost of the IK step
                    guarded += unsafe.sum()
                    q_des, _ = switch_command(
                        world.kin, obs.q, residual, obs.T_base_target, unsafe.float(), 0.5,
                        q_lower, q_upper, max_joint_step, max_ee_step, cfg.ik_iterations,
                    )  # fmt: skip
                out = world.step(q_des)
                reward = out.reward.float()
                costs = out.costs.float()
                timeouts = out.timeouts.float()
                # Time-out bootstrap (rsl_rl): r_t += gamma * V(s_t) on truncation, for the reward and the costs.
                reward_b = reward + cfg.gamma * value * timeouts
                costs_b = costs + cfg.gamma * cost_values * timeouts[:, None]
                storage.add(
                    o, u, log_prob(dist, u), dist.mean, dist.stddev, reward_b, costs_b, out.dones,
                    value, cost_values, u_nominal, imitation_w, acted,
                )  # fmt: skip
                _accumulate(sums, out, costs)
                ep_return += reward
                ep_len += 1
                done = out.dones.bool()
                d = done.float()
                fin += torch.stack([(ep_return * d).sum(), (ep_len * d).sum(), d.sum()])
                ep_return *= 1.0 - d
                ep_len *= 1.0 - d
                perception.reset(done)
                fresh = done
                obs = out.obs
                feat = perception.observe_world(obs, clearance=need_clearance)
            q_ik_last = world.nominal_action() if "ik_step" in policy.inputs else None
            extra = policy_inputs(policy.inputs, q=obs.q, q_ik=q_ik_last, action_scale=policy.action_scale,
                                  clearance=feat.clearance, closing=feat.closing)  # fmt: skip
            last_o = policy.obs(feat.latent, obs.proprio, extra)
            last_value, last_cost_values = policy.ac.values(last_o)
        storage.compute_returns(last_value, last_cost_values, cfg.gamma, cfg.lam)
        t_collect = time.perf_counter() - t_iter
        # J_Ci: the batch mean of the cost critics' targets (discounted cost-to-go of visited states).
        j_costs = storage.cost_returns.mean(dim=(0, 1))

        # ---------------- update: num_epochs x num_minibatches ----------------
        stats = _update(policy, optimizer, storage, cfg, kappa, j_costs, cost_limits_j, w_imitation, lr, gen)
        lr = stats.pop("lr")
        it += 1
        env_steps += cfg.batch_size
        dt_iter = time.perf_counter() - t_iter
        steps = float(cfg.num_steps * N)
        host = {k: v.cpu() for k, v in sums.items()}  # one transfer per iteration
        scalars = {f"reward/{k[2:]}": float(v) / steps for k, v in host.items() if k.startswith("r_")}
        cost_sums = host["costs"].tolist()
        kappa_l, j_l = kappa.tolist(), j_costs.tolist()
        for i, name in enumerate(COST_NAMES):
            scalars[f"cost_rate/{name}"] = cost_sums[i] / steps
            scalars[f"kappa/{name}"] = kappa_l[i]
            scalars[f"j_cost/{name}"] = j_l[i]
        scalars["reward/total"] = float(host["reward"]) / steps
        scalars["track/within_1cm"] = float(host["within_1cm"]) / steps
        f_ret, f_len, f_n = fin.tolist()
        if f_n > 0:
            scalars["episode/return"] = f_ret / f_n
            scalars["episode/length"] = f_len / f_n
        scalars.update({f"train/{k}": v for k, v in stats.items()})
        scalars["train/lr"] = lr
        scalars["train/imitation_weight"] = w_imitation
        if teacher is not None:
            scalars["train/teacher_departure_share"] = float(departures) / steps
        if cfg.rollout_guard_cost is not None:
            scalars["train/guarded_share"] = float(guarded) / steps
        if cfg.rollout_switch:
            scalars["train/policy_share"] = float(acted_ticks) / steps
        scalars["perf/steps_per_s"] = steps / dt_iter
        scalars["perf/collect_s"] = t_collect
        scalars["perf/update_s"] = dt_iter - t_collect
        if writer is not None and it % cfg.log_interval == 0:
            for k, v in scalars.items():
                writer.add_scalar(k, v, env_steps)
        elapsed = time.perf_counter() - t_start
        out_of_time = elapsed >= budget_s
        if it % cfg.save_interval == 0 or it >= total_iters or out_of_time:
            _save_checkpoint(
                ckpt_path,
                {
                    "iteration": it,
                    "env_steps": env_steps,
                    "lr": lr,
                    "policy": policy.state_dict(),
                    "policy_hparams": policy.hparams,
                    "optimizer": optimizer.state_dict(),
                    "config": cfg.to_dict(),
                },
            )
        bar.update(min(round(elapsed), bar.total) - bar.n if by_time else 1)
        postfix = {
            "it": it,
            "r": f"{scalars['reward/total']:.2f}",
            "coll": f"{scalars['cost_rate/collision']:.4f}",
            "kl": f"{stats['kl']:.4f}",
            "sps": f"{scalars['perf/steps_per_s']:.0f}",
        }
        if teacher is not None:
            postfix["imit"] = f"{stats['imitation']:.4f}"
            postfix["evade"] = f"{scalars['train/teacher_departure_share']:.3f}"
        if cfg.rollout_guard_cost is not None:
            postfix["guard"] = f"{scalars['train/guarded_share']:.3f}"
        if cfg.rollout_switch:
            postfix["policy"] = f"{scalars['train/policy_share']:.3f}"
        bar.set_postfix(postfix)
        if it % cfg.log_interval == 0:
            lo, hi = progress_span
            frac = max((it - start_iter) / max(1, total_iters - start_iter), elapsed / budget_s)
            frac = min(1.0, frac)
            emit_progress(
                lo + (hi - lo) * frac,
                eta_s=max(0.0, min(budget_s - elapsed, dt_iter * (total_iters - it))),
                metrics={
                    "policy_iteration": it,
                    "env_steps": env_steps,
                    "reward": scalars["reward/total"],
                    "collision_rate": scalars["cost_rate/collision"],
                    "tool_violation_rate": scalars["cost_rate/tool_violation"],
                    "steps_per_s": scalars["perf/steps_per_s"],
                },
                message="policy",
            )
        if on_iteration is not None:
            on_iteration(it, scalars)
        if out_of_time:
            break
    bar.close()
    if writer is not None:
        writer.flush()
        writer.close()
    return TrainResult(policy, it, env_steps, time.perf_counter() - t_start, scalars)


def _accumulate(sums: dict[str, torch.Tensor], out: Any, costs: torch.Tensor) -> None:
    """Add this tick's per-term rewards, costs and tracking to the iteration sums (N-summed, on device)."""

    def add(key: str, v: torch.Tensor) -> None:
        sums[key] = sums[key] + v if key in sums else v.clone()

    add("reward", out.reward.sum())
    for k, v in out.rewards.items():
        add(f"r_{k}", v.sum())
    add("costs", costs.sum(0))
    o = out.obs
    err = (o.T_base_ee[:, :3, 3] - o.T_base_target[:, :3, 3]).norm(dim=-1)
    add("within_1cm", (err < 0.01).float().sum())


def _update(
    policy: Policy,
    optimizer: torch.optim.Optimizer,
    storage: RolloutStorage,
    cfg: P3OConfig,
    kappa: torch.Tensor,
    j_costs: torch.Tensor,
    cost_limits_j: torch.Tensor,
    w_imitation: float,
    lr: float,
    gen: torch.Generator,
) -> dict[str, float]:
    """P3O updates over the rollout; returns mean losses, the last KL and the (adapted) learning rate."""
    acc: dict[str, torch.Tensor] = {}
    n = 0
    kl_val = 0.0
    for mb in storage.minibatches(cfg.num_minibatches, cfg.num_epochs, gen):
        dist = policy.ac.distribution(mb.obs)
        new_logp = log_prob(dist, mb.actions)
        # the policy terms count the ticks where its action was executed (P3OConfig.rollout_switch)
        mask = mb.acted > 0.5
        n_acted = int(mask.sum())
        sel = None if n_acted == mask.numel() else mask

        def pick(t: torch.Tensor, sel: torch.Tensor | None = sel) -> torch.Tensor:
            return t if sel is None else t[sel]

        with torch.no_grad():
            kl = (
                gaussian_kl(pick(mb.old_mu), pick(mb.old_std), pick(dist.mean), pick(dist.stddev))
                if n_acted
                else torch.zeros((), device=mb.obs.device)
            )
            kl_val = float(kl)
            if cfg.desired_kl > 0:
                # Adaptive learning rate (rsl_rl): shrink when the policy moved too far, grow when too little.
                if kl_val > 2.0 * cfg.desired_kl:
                    lr = max(1e-5, lr / 1.5)
                elif 0.0 < kl_val < 0.5 * cfg.desired_kl:
                    lr = min(cfg.max_learning_rate, lr * 1.5)
                for g in optimizer.param_groups:
                    g["lr"] = lr
        if n_acted >= 2:  # (advantage normalization needs two samples)
            terms = p3o_policy_loss(
                pick(new_logp), pick(mb.old_logp), pick(mb.advantages), pick(mb.cost_advantages), j_costs,
                cost_limits_j, kappa, cfg.clip, cfg.gamma,
            )  # fmt: skip
            entropy = pick(dist.entropy().sum(-1)).mean()
        else:  # the policy acted nowhere in this minibatch: only the critics (and imitation) learn
            zero = new_logp.sum() * 0.0
            zeros = zero.expand(len(cost_limits_j))
            terms = P3OLossTerms(zero, zero, zeros, zeros, zero)
            entropy = zero
        value, cost_values = policy.ac.values(mb.obs)
        value_loss = (mb.returns - value).square().mean()
        cost_value_loss = (mb.cost_returns - cost_values).square().sum(-1).mean()
        imitation = imitation_loss(dist.mean, mb.nominal, mb.imitation_weight)
        loss = (
            cfg.rl_loss_weight * (terms.total - cfg.entropy_coef * entropy)
            + cfg.value_coef * value_loss
            + cfg.cost_value_coef * cost_value_loss
            + w_imitation * imitation
        )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.ac.parameters(), cfg.max_grad_norm)
        optimizer.step()
        vals = {
            "loss": loss,
            "reward_surrogate": terms.reward_surrogate,
            "cost_penalty": terms.cost_penalties.sum(),
            "value_loss": value_loss,
            "cost_value_loss": cost_value_loss,
            "entropy": entropy,
            "imitation": imitation,
            "clip_fraction": terms.clip_fraction,
        }
        for k, v in vals.items():
            acc[k] = acc[k] + v.detach() if k in acc else v.detach().clone()
        n += 1
    out = {k: float(v) / max(1, n) for k, v in acc.items()}
    out["kl"] = kl_val
    out["action_std"] = float(policy.ac.log_std.detach().exp().mean())
    out["lr"] = lr
    if not all(math.isfinite(v) for v in out.values()):
        raise ToolawareError(f"P3O update diverged (non-finite losses): {out}")
    return out


def _summary_writer(path: Path) -> Any:
    """A TensorBoard SummaryWriter, or None if tensorboard is not installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # pragma: no cover - tensorboard is a dependency; the GPU box has it too
        return None
    return SummaryWriter(str(path))


__all__ = [
    "CHECKPOINT_NAME",
    "Perceived",
    "TrainResult",
    "WorldLike",
    "action_scale_for",
    "imitation_weight",
    "make_policy",
    "train_policy",
]
