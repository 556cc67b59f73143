"""Evaluation with the paper's Table II protocol in the batched world.

About ``episodes`` episodes per interaction mode (Protective, Engage) of ``control.episode_s`` (10 s) are
run in parallel, each with its own random scene, tool box and free-space target (ESDF > 0.1 m, from the
world's sampler). The same episodes (same world seed) are run by each controller:

* ``ours``: frozen perception -> policy -> the critic switch (IK refinement seeded by ``q + a`` when
  ``V < threshold``, the policy output otherwise);
* ``rl_only``: the policy output ``q + a`` always (no switch);
* ``ik_only``: the nominal differential IK of the world;
* ``random`` (optional): uniformly random residuals within the policy's bounds, a floor to compare to;
* ``gt_switch``, ``teacher`` (optional diagnostics): see ``DIAGNOSTIC_CONTROLLERS``.

Only each env's first episode counts. Metrics, in percent of episodes:
``success`` = no body collision and the flange within 1 cm and 5 deg of the target during the whole
final ``hold_s`` of the episode (it reached and stayed); ``collision`` = a body collision happened;
``tool_violation`` = a tool-region violation happened (Protective only). Also ``ik_branch`` (share of
ticks on the IK branch, ``ours`` only) and ``reach_time_s`` (mean first time within tolerance, over
successful episodes).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from tqdm import tqdm

from toolaware_core.perception.features import MODE_ENGAGE, MODE_PROTECTIVE
from toolaware_core.policy.actor_critic import Policy
from toolaware_core.policy.config import P3OConfig
from toolaware_core.policy.guard import SwitchGuard
from toolaware_core.policy.inputs import CLOSING_TAU_S, policy_inputs
from toolaware_core.policy.observer import PerceptionMemory
from toolaware_core.policy.perceived_scene import PerceivedScene, PerceivedSceneConfig
from toolaware_core.policy.runner import action_scale_for
from toolaware_core.policy.switch import critic_value, so3_log, switch_command
from toolaware_core.policy.teacher import SamplingTeacher, TeacherConfig
from toolaware_core.workcell.schema import Workcell

CONTROLLERS = ("ours", "rl_only", "ik_only")
"""Controllers evaluated by default, in report order."""
DIAGNOSTIC_CONTROLLERS = ("gt_switch", "guarded", "teacher", "perceived_teacher", "random")
"""Controllers evaluated on request: ``gt_switch`` is ours with the critic replaced by ground truth
(the RL branch while the body, or in Protective mode the tool box, is within ``gt_switch_clearance_m``
of an obstacle or closing in on it faster than ``gt_switch_ttc_s`` would allow): what a perfect critic
of that kind would give with this policy. ``teacher``: the privileged sampling teacher of policy training
(:mod:`toolaware_core.policy.teacher`, ground truth), a reference of what evasion in these scenes can
reach. ``perceived_teacher``: the same teacher measuring against the frozen perception's predicted cells
(:mod:`toolaware_core.policy.perceived_scene`): what that sampling controller reaches with this perception.
``guarded``: ours whose switch also hands the robot to the policy where the perceived teacher's check of
the nominal IK step alone fails (its cost, :meth:`SamplingTeacher.nominal_cost`, above
``EvalConfig.guard_cost``): the learned critic with a model-based veto on the perceived cells.
``random``: uniformly random residuals."""
POLICY_CONTROLLERS = ("ours", "rl_only", "gt_switch", "guarded")
"""Controllers that run the policy on the perception latent (they need both)."""
PERCEPTION_CONTROLLERS = (*POLICY_CONTROLLERS, "perceived_teacher")
"""Controllers that run the frozen perception."""
MODES = {"protective": MODE_PROTECTIVE, "engage": MODE_ENGAGE}
"""Mode names and their feature values."""

WorldFactory = Callable[[int, int, float | None], Any]
"""(num_envs, seed, mode value or None) -> a batched world (None: the mode is drawn per episode)."""
PerceptionFactory = Callable[[int], PerceptionMemory]
"""num_envs -> the frozen perception with a fresh memory for that many envs."""


@dataclass(frozen=True)
class EvalConfig:
    """Protocol constants of :func:`evaluate`."""

    episodes: int = 1000
    """Episodes per mode (each controller runs the same ones)."""
    max_envs: int = 4096
    """Parallel envs per chunk (episodes are run in chunks of at most this many)."""
    pos_tol_m: float = 0.01
    """Success position tolerance [m]."""
    rot_tol_deg: float = 5.0
    """Success orientation tolerance [deg]."""
    hold_s: float = 1.0
    """The flange must stay within tolerance for the whole final hold_s of the episode [s]."""
    seed: int = 12345
    """World seed of the evaluation episodes (other than training seeds)."""
    switch_threshold: float = 0.8
    """Critic value below which ``ours`` takes the IK branch."""
    ik_iterations: int = 3
    """Gauss-Newton iterations of the IK branch per tick."""
    gt_switch_clearance_m: float = 0.05
    """``gt_switch``: ground-truth clearance below which the policy acts [m] (the tool box's counts from
    the tool constraint's half-voxel margin)."""
    gt_switch_ttc_s: float = 0.5
    """``gt_switch``: time to contact (clearance over its closing speed) below which the policy acts [s]."""
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    """``teacher``, ``perceived_teacher`` and ``guarded``: the teacher's constants."""
    guard_cost: float = 0.0
    """``guarded``: the nominal step's perceived teacher cost above which the policy acts."""
    guard_hold_s: float = 0.0
    """``guarded``: once fired, the guard stays on this long [s]."""


def gt_danger(
    clear: torch.Tensor, clear_prev: torch.Tensor, dt: float, clearance_m: float, ttc_s: float
) -> torch.Tensor:
    """(N,) bool: clearance below ``clearance_m``, or closing so fast that it reaches 0 within ``ttc_s``
    (clearance < ttc_s * closing speed, closing speed = (clear_prev - clear) / dt > 0)."""
    closing = (clear_prev - clear) / dt
    return (clear < clearance_m) | ((closing > 0) & (clear < ttc_s * closing))


def _mode_metrics(
    collided: torch.Tensor, tool: torch.Tensor, success: torch.Tensor, reach_t: torch.Tensor, ik: torch.Tensor
) -> dict[str, float]:
    n = max(1, collided.numel())
    ok = success.bool()
    return {
        "episodes": float(collided.numel()),
        "success": 100.0 * float(ok.sum()) / n,
        "collision": 100.0 * float(collided.sum()) / n,
        "tool_violation": 100.0 * float(tool.sum()) / n,
        "ik_branch": 100.0 * float(ik.float().mean()) if ik.numel() else 0.0,
        "reach_time_s": float(reach_t[ok].mean()) if bool(ok.any()) else math.nan,
    }


@torch.no_grad()
def run_episodes(
    world: Any,
    controller: str,
    workcell: Workcell,
    cfg: EvalConfig,
    *,
    policy: Policy | None = None,
    perception: PerceptionMemory | None = None,
    seed: int,
    show_progress: bool = False,
) -> dict[str, torch.Tensor | float]:
    """Run one episode per env with one controller; per-env outcomes (N,): ``collided``, ``tool``,
    ``success`` (bool), ``reach_t`` [s] (-dt if never), ``mode`` (of the episode), ``ik`` (share of ticks
    on the IK branch)."""
    obs = world.reset(seed=seed)
    N, nq = obs.q.shape
    device = obs.q.device
    dt = workcell.dt
    steps = int(round(workcell.control.episode_s / dt))
    hold = max(1, int(round(cfg.hold_s / dt)))
    chain = world.chain
    q_lower = torch.as_tensor(chain.q_lower, dtype=obs.q.dtype, device=device)
    q_upper = torch.as_tensor(chain.q_upper, dtype=obs.q.dtype, device=device)
    dq_max = torch.as_tensor(chain.dq_max, dtype=obs.q.dtype, device=device)
    max_joint_step = workcell.limits.joint_speed_fraction * dq_max * dt
    max_ee_step = workcell.limits.ee_speed * dt
    needs_policy = controller in POLICY_CONTROLLERS
    needs_perception = controller in PERCEPTION_CONTROLLERS
    if needs_policy and (policy is None or perception is None):
        raise ValueError(f"controller {controller!r} needs a policy and a perception model")
    if needs_perception and perception is None:
        raise ValueError(f"controller {controller!r} needs a perception model")
    gen = torch.Generator(device=device).manual_seed(seed + 7)
    feat = None
    need_clearance = needs_policy and policy is not None and "clearance" in policy.inputs
    if perception is not None and needs_perception:
        perception.reset()
        if needs_policy and policy is not None and "closing" in policy.inputs:
            perception.track_closing(workcell.workspace.resolution, dt, CLOSING_TAU_S)
        feat = perception.observe_world(obs, clearance=need_clearance)
    alive = torch.ones(N, dtype=torch.bool, device=device)
    collided = torch.zeros(N, dtype=torch.bool, device=device)
    tool = torch.zeros(N, dtype=torch.bool, device=device)
    within_run = torch.zeros(N, dtype=torch.long, device=device)  # consecutive ticks within tolerance
    first_reach = torch.full((N,), -1, dtype=torch.long, device=device)
    mode0 = obs.mode.clone()
    ik_ticks = torch.zeros(N, device=device)
    scene = None
    fresh = torch.ones(N, dtype=torch.bool, device=device)  # envs whose episode begins this tick
    guard = None
    if controller == "guarded":
        assert perception is not None and policy is not None
        guard = SwitchGuard(  # the policy's action bound, as the runtime guard's
            world,
            perception.model,
            workcell,
            policy.action_scale,
            cfg.teacher,
            cfg.guard_cost,
            cfg.guard_hold_s,
        )
    if controller == "perceived_teacher":
        assert perception is not None
        scene_cfg = PerceivedSceneConfig(closing_tau_s=cfg.teacher.closing_tau_s)
        scene = PerceivedScene.for_perception(world, perception.model, workcell, scene_cfg)
    if controller in ("teacher", "perceived_teacher"):  # the bound of a default-configured policy's actions
        teacher = SamplingTeacher(
            scene or world, action_scale_for(workcell, dq_max, P3OConfig()), cfg.teacher
        )
    if controller == "gt_switch":
        margin = 0.5 * float(workcell.workspace.resolution)  # the tool constraint flags corner ESDF < res / 2
        body_c, tool_c = world.clearances()
        body_p, tool_p = body_c.clone(), tool_c.clone()
    rot_tol = math.radians(cfg.rot_tol_deg)
    for t in tqdm(range(steps), desc=f"eval {controller}", disable=not show_progress, leave=False):
        # tolerance check on the current state (before this tick's action)
        pe = (obs.T_base_ee[:, :3, 3] - obs.T_base_target[:, :3, 3]).norm(dim=-1)
        re = so3_log(obs.T_base_target[:, :3, :3] @ obs.T_base_ee[:, :3, :3].transpose(1, 2)).norm(dim=-1)
        within = (pe < cfg.pos_tol_m) & (re < rot_tol) & alive
        within_run = torch.where(within, within_run + 1, torch.zeros_like(within_run))
        first_reach = torch.where(within & (first_reach < 0), torch.full_like(first_reach, t), first_reach)
        if controller == "ik_only":
            q_des = world.nominal_action()
        elif controller in ("teacher", "perceived_teacher"):
            if scene is not None:
                assert feat is not None
                scene.update(feat.occupancy, obs.proprio, reset=fresh, near_points=obs.near_points)
            q_des = teacher.act(obs.q, obs.mode, target_error=pe)
        elif controller == "random":
            scale = workcell.limits.joint_speed_fraction * dq_max * dt
            u = torch.rand(N, nq, generator=gen, device=device) * 2.0 - 1.0
            q_des = torch.minimum(torch.maximum(obs.q + u * scale, q_lower), q_upper)
        else:
            assert policy is not None and feat is not None
            q_ik = world.nominal_action() if ("ik_step" in policy.inputs or guard is not None) else None
            extra = policy_inputs(
                policy.inputs, q=obs.q, q_ik=q_ik, action_scale=policy.action_scale, clearance=feat.clearance,
                closing=feat.closing,
            )  # fmt: skip
            a = policy.act(feat.latent, obs.proprio, deterministic=True, extra=extra)
            if controller == "rl_only":
                q_des = torch.minimum(torch.maximum(obs.q + a, q_lower), q_upper)
            else:
                if controller == "gt_switch":
                    danger = gt_danger(body_c, body_p, dt, cfg.gt_switch_clearance_m, cfg.gt_switch_ttc_s)
                    danger |= (obs.mode == MODE_PROTECTIVE) & gt_danger(
                        tool_c - margin, tool_p - margin, dt, cfg.gt_switch_clearance_m, cfg.gt_switch_ttc_s
                    )
                    v = danger.to(obs.q.dtype)  # 1 = the policy acts (any threshold in (0, 1) splits it)
                else:
                    v = critic_value(feat.v_body, feat.v_tool, obs.mode)
                if guard is not None:
                    assert q_ik is not None
                    unsafe = guard.unsafe(
                        feat.occupancy, obs.proprio, obs.q, obs.mode, q_ik, pe, reset=fresh,
                        near_points=obs.near_points,
                    )  # fmt: skip
                    v = torch.where(unsafe, torch.ones_like(v), v)
                q_des, use_ik = switch_command(
                    world.kin, obs.q, a, obs.T_base_target, v, cfg.switch_threshold, q_lower, q_upper,
                    max_joint_step, max_ee_step, cfg.ik_iterations,
                )  # fmt: skip
                ik_ticks += (use_ik & alive).float()
        out = world.step(q_des)
        fresh = out.dones.bool()
        costs = out.costs
        collided |= alive & (costs[:, 0] > 0)
        tool |= alive & (costs[:, 1] > 0)
        alive &= ~out.dones.bool() | (torch.as_tensor(t == steps - 1, device=device))
        obs = out.obs
        if controller == "gt_switch":
            body_p, tool_p = body_c, tool_c
            body_c, tool_c = world.clearances()
            reset = out.dones.bool()  # a new episode has no closing speed yet
            body_p = torch.where(reset, body_c, body_p)
            tool_p = torch.where(reset, tool_c, tool_p)
        if perception is not None and needs_perception:
            perception.reset(out.dones.bool())
            feat = perception.observe_world(obs, clearance=need_clearance)
    success = (~collided) & (within_run >= min(hold, steps)) & alive
    reach_t = first_reach.float() * dt
    return {
        "collided": collided,
        "tool": tool,
        "success": success,
        "reach_t": reach_t,
        "mode": mode0,
        "ik": ik_ticks / float(steps),
    }


def evaluate(
    make_world: WorldFactory,
    workcell: Workcell,
    cfg: EvalConfig,
    *,
    policy: Policy | None = None,
    make_perception: PerceptionFactory | None = None,
    controllers: tuple[str, ...] = CONTROLLERS,
    show_progress: bool = True,
) -> dict[str, Any]:
    """The Table II metrics of each controller and mode.

    Both modes run in one batched world (``make_world(n, seed, None)``: the mode is drawn per episode,
    Engage or Protective with probability 1/2), ``2 * episodes`` envs in chunks of ``max_envs``; each env's
    first-episode mode decides which table it counts in. Every controller runs the same episodes.

    Returns:
        ``{"episodes": n, "protective": {...}, "engage": {...}, "rl_only": {"protective": ..., "engage": ...},
        "ik_only": {...}, ...}``: the first controller's metrics at the top level (``ours`` by default),
        the others under their names; rates in percent, ``reach_time_s`` in seconds, ``episodes`` per mode.
    """
    unknown = [c for c in controllers if c not in CONTROLLERS + DIAGNOSTIC_CONTROLLERS]
    if unknown:
        raise ValueError(f"controllers: got {unknown}; allowed: {list(CONTROLLERS + DIAGNOSTIC_CONTROLLERS)}")
    total = 2 * cfg.episodes
    results: dict[str, Any] = {"episodes": total}
    worlds: dict[int, Any] = {}  # one world per chunk, reset with the chunk's seed for every controller
    for ctrl in controllers:
        parts: dict[str, list[torch.Tensor]] = {
            "collided": [],
            "tool": [],
            "success": [],
            "reach_t": [],
            "mode": [],
            "ik": [],
        }
        done, chunk = 0, 0
        while done < total:
            n = min(cfg.max_envs, total - done)
            seed = cfg.seed + 1000 * chunk
            if chunk not in worlds:
                worlds[chunk] = make_world(n, seed, None)
            world = worlds[chunk]
            uses_perception = ctrl in PERCEPTION_CONTROLLERS
            perception = make_perception(n) if (make_perception is not None and uses_perception) else None
            r = run_episodes(
                world, ctrl, workcell, cfg, policy=policy, perception=perception, seed=seed,
                show_progress=show_progress,
            )  # fmt: skip
            for k in parts:
                v = r[k]
                assert isinstance(v, torch.Tensor)
                parts[k].append(v.cpu())
            done += n
            chunk += 1
        cat = {k: torch.cat(v) for k, v in parts.items()}
        per_mode: dict[str, dict[str, float]] = {}
        for mode_name, mode_value in MODES.items():
            sel = cat["mode"] == mode_value
            m = _mode_metrics(cat["collided"][sel], cat["tool"][sel], cat["success"][sel], cat["reach_t"][sel],
                              cat["ik"][sel])  # fmt: skip
            per_mode[mode_name] = m
        if ctrl == controllers[0]:
            results.update(per_mode)
            results["controller"] = ctrl
        else:
            results[ctrl] = per_mode
    return results
