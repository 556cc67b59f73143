"""A privileged sampling teacher for the evasion policy (ground truth, batched world only).

The policy sees only the perception latent and proprioception. The teacher sees the world's ground truth
(obstacle prisms and their velocities, the robot's capsules, the tool box) and picks, every tick and for
every env, the joint step that stays closest to the nominal differential-IK step while not closing in
on any obstacle:

1. Candidates (N, K, nq): the nominal IK step ``d_ik`` itself, holding still, and ``alpha_k d_ik + noise``
   with ``alpha_k`` from 1 down to -0.5 (slowing down, backing off) and Gaussian noise of one step's size
   (sideways evasion); every candidate is clipped to the policy's action bound (the joint-speed
   constraint).
2. Each candidate is checked at the horizons ``horizons_s``: the robot at ``q + step * ticks``
   (extrapolated at most ``robot_horizon_s``), the obstacles moved along their current velocities
   (:meth:`BatchedWorld.clearances_at`).
3. Cost = sum_j ((step_j - d_ik_j) / bound_j)^2 (tracking) + weight / d0^2 * sum over horizons of
   sum_capsules ReLU(min(d0, c_now) - c)^2 (+ the same for the tool box in Protective mode, with its own
   ``d0 = tool_clearance_m``, and a self-collision counted as c = -d0 on every capsule): a capsule may
   not come closer than it is now
   while it is within ``d0 = clearance_m`` of an obstacle, and is free farther out (with
   ``near_target_m``, d0 shrinks near the target: :func:`body_clearance`). Measured per capsule
   against its own current clearance, a pair that never changes (a link resting next to a fixture) costs
   nothing. With ``approach_tau_s`` the bound loosens with the horizon h instead (a velocity damper):
   min(d0, c_now) falls toward ``approach_floor_m`` as exp(-h / tau), so a capsule may close in ever
   slower and slide along an obstacle.
   With ``detour``, where the nominal step is penalized the tracking term rewards the flange's progress
   toward its target instead (:func:`detour_tracking`), so the arm goes around rather than waits.
4. The cheapest candidate wins; ties (nothing near) pick the nominal IK step exactly. With
   ``softmin_temperature``, where the nominal step is not the cheapest, the step is instead the
   softmin-weighted mean of the candidates (:func:`select_step`).

With ``TeacherConfig.scene = "perceived"`` the clearances come from the perception model's predicted
occupancy instead of the ground truth (:mod:`toolaware_core.policy.perceived_scene`); everything else is
the same.

Training uses it as the imitation target of :func:`~toolaware_core.policy.runner.train_policy`
(``P3OConfig.imitation_target = "teacher"``): on the student's own rollouts, so the student learns the
teacher's action in the states it visits (DAgger). The evaluation can run it as the diagnostic controller
``teacher``, a privileged reference of what evasion in these scenes can reach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.perception.features import MODE_PROTECTIVE

TEACHER_SCENES = ("world", "perceived")
"""Values of :attr:`TeacherConfig.scene`."""


@dataclass(frozen=True)
class TeacherConfig:
    """Constants of :class:`SamplingTeacher`."""

    candidates: int = 64
    """Candidate joint steps K per env and tick (the nominal step and holding still among them)."""
    horizons_s: tuple[float, ...] = (0.06, 0.16, 0.3, 0.5)
    """Look-ahead times at which every candidate is checked [s]."""
    robot_horizon_s: float = 0.1
    """The candidate step is extrapolated at most this long [s] (the robot re-plans every tick; the
    obstacles are extrapolated over the whole horizon)."""
    clearance_m: float = 0.05
    """d0: within this clearance a capsule (or the tool box) may not close in [m]."""
    tool_clearance_m: float | None = 0.02
    """d0 of the tool box alone (Protective mode), measured from the tool constraint's threshold [m];
    None: ``clearance_m``. The tool box hangs below the flange, often near the table at a low target,
    so a smaller d0 lets the teacher reach such targets: on 50 CPU episodes per mode, same IK, Protective
    success 54.34 % with 5 cm, 67.39 % with 2 cm, tool violations 4.34 % both. On the 1,000 H100 episodes
    (the IK's roll fix landed at the same time) the tool violations rose from 1.47 to 3.37 %
    (docs/policy.md, session 7)."""
    clearance_weight: float = 100.0
    """Weight of the clearance term against the tracking term."""
    noise: float = 1.0
    """Standard deviation of the candidates' noise, in action bounds."""
    seed: int = 0
    """Seed of the candidates' noise."""
    fixed_candidates: bool = False
    """Draw the candidates' noise once (one set of K directions for every env and tick) instead of every
    tick: the teacher's step is then a function of the state (with fresh noise two draws on the same
    states agree with a mean cosine of 0.702 where both depart). Measured offline (docs/policy.md,
    session 8): a student fits it better on the training episodes and worse on held-out ones, so the
    default stays fresh noise."""
    scene: str = "world"
    """What the teacher measures clearances against: ``"world"``, the batched world's ground truth (the
    privileged teacher), or ``"perceived"``, the cells the frozen perception model predicts occupied plus
    the known robot and fixtures (:class:`~toolaware_core.policy.perceived_scene.PerceivedScene`): a
    teacher whose steps are a function of what the student sees."""
    closing_tau_s: float | None = 0.5
    """``scene = "perceived"`` only: the averaging time of the perceived closing-speed estimate [s]
    (:attr:`~toolaware_core.policy.perceived_scene.PerceivedSceneConfig.closing_tau_s`); None: a static
    perceived scene. On the 50 CPU episodes per mode (d0 10 cm), static: Protective 63.04 / 17.39 /
    19.56 %, Engage 55.55 / 16.66 %; 0.5 s: 47.82 / 0.0 / 6.52 %, 40.74 / 1.85 % (docs/policy.md,
    session 10)."""
    near_target_m: float | None = None
    """Within this distance of the target (the flange's position error) the body d0 falls linearly from
    ``clearance_m`` to ``clearance_near_m`` [m]; None: one d0 everywhere. Targets lie in free space but
    often beside an obstacle, and with one d0 of 10 cm the rule "do not close in" stopped the perceived
    teacher a median 2.3 cm short of such targets. On the 50 CPU episodes per mode (perceived, closing
    speeds over 0.5 s, d0 10 cm), Protective success / collision / tool violation and Engage success /
    collision: without it 47.82 / 0.0 / 6.52 % and 40.74 / 1.85 %; with 0.15 m and 3 cm 56.52 / 2.17 /
    8.69 % and 68.51 / 1.85 % (docs/policy.md, session 11)."""
    clearance_near_m: float = 0.03
    """The body d0 at the target itself when ``near_target_m`` is set [m]."""
    approach_tau_s: float | None = None
    """None: within d0 a capsule may not close in at all (step 3). A time constant tau > 0 [s]: the
    velocity-damper rule instead (Faverjon and Tournassoud 1987; Kanoun et al. 2011). At horizon h a
    capsule may come as close as ``floor + (r - floor) * exp(-h / tau)``, where r = min(d0, c_now) and
    floor = ``approach_floor_m``, so it may close in on an obstacle ever slower as it nears the floor
    (approach speed at most (d - floor) / tau) and slide along it. The tool box keeps the strict rule.
    With the strict rule the privileged teacher (d0 10 cm) stopped short in 17 of 100 episodes that the
    nominal IK alone reaches without a collision. On those 100 (d0 10 cm falling to 3 cm near the target)
    the damper at 0.3 s raised the privileged teacher's successes from 69 to 78 (collisions 1 -> 2); the
    perceived teacher's went from 63 to 66, but its collisions from 2 to 10 (floor 2 cm) or 4 (floor
    4.5 cm) (docs/policy.md, session 14)."""
    approach_floor_m: float = 0.02
    """With ``approach_tau_s``: the clearance the damper lets a capsule approach [m], in [0, d0) (a
    candidate below it is penalized as before)."""
    detour: bool = False
    """False: the tracking term is the distance to the nominal step (step 3), so where that step is
    penalized the teacher takes the safe candidate nearest to it, most often holding still in front of
    the obstacle. True: in those states (the nominal step's clearance penalty > 0) a candidate's
    tracking term is ``(1 - clip(p_k / p_0, -1, 1)) |d_ik / bound|^2`` instead (:func:`detour_tracking`),
    p = how much the step brings the flange closer to its target position (p_0: the nominal step's), so
    the safe candidate that makes the most progress wins and the arm slides around the obstacle; holding
    still costs what it did, the nominal step 0. On the 100 diagnostic episodes (damper 0.3 s, d0 10 cm
    falling to 3 cm) the privileged teacher's successes went from 78 to 81, its collisions from 2 to 4
    and its Protective tool violations from 2 to 5 (on 200 per mode: 1.44 -> 12.56 % tool violations);
    the perceived teacher's (strict rule) successes from 63 to 61 and collisions from 2 to 6
    (docs/policy.md, session 15)."""
    near_points: bool = False
    """``scene = "perceived"`` only: the scene also sees the measured obstacle returns next to the robot
    (:mod:`toolaware_core.perception.near_points`), inside the cells' 5.5 cm shell; the training world is
    then built with ``WorldConfig.near_points``."""
    softmin_temperature: float | None = None
    """None: the cheapest candidate wins (step 4). A temperature T > 0: the step is the mean of the
    candidates weighted by softmax(-(cost - min cost) / T), a smoother function of the state, wherever
    the nominal step is not the cheapest (where it is, it is taken exactly: averaging in the slower
    candidates everywhere stalls the arm near its target; ungated, T = 1 reached 2.17 % / 18.51 % of the
    Protective / Engage episodes on the 50 CPU ones)."""

    def __post_init__(self) -> None:
        if self.candidates < 2:
            raise ToolawareError(f"teacher candidates: got {self.candidates}; allowed: >= 2")
        if not self.horizons_s or any(not h > 0 for h in self.horizons_s):
            raise ToolawareError(
                f"teacher horizons_s: got {self.horizons_s}; allowed: one or more times > 0 [s]"
            )
        for name in ("robot_horizon_s", "clearance_m", "clearance_weight"):
            v = getattr(self, name)
            if not v > 0:
                raise ToolawareError(f"teacher {name}: got {v}; allowed: > 0")
        if self.near_target_m is not None and not self.near_target_m > 0:
            raise ToolawareError(f"teacher near_target_m: got {self.near_target_m}; allowed: > 0 [m] or none")
        if self.near_target_m is not None and not 0 < self.clearance_near_m <= self.clearance_m:
            raise ToolawareError(
                f"teacher clearance_near_m: got {self.clearance_near_m}; allowed: in (0, clearance_m = "
                f"{self.clearance_m}] [m]"
            )
        if self.approach_tau_s is not None and not self.approach_tau_s > 0:
            raise ToolawareError(
                f"teacher approach_tau_s: got {self.approach_tau_s}; allowed: > 0 [s] or none"
            )
        if self.approach_tau_s is not None and not 0 <= self.approach_floor_m < self.clearance_m:
            raise ToolawareError(
                f"teacher approach_floor_m: got {self.approach_floor_m}; allowed: in [0, clearance_m = "
                f"{self.clearance_m}) [m]"
            )
        if self.tool_clearance_m is not None and not self.tool_clearance_m > 0:
            raise ToolawareError(
                f"teacher tool_clearance_m: got {self.tool_clearance_m}; allowed: > 0 or none"
            )
        if self.softmin_temperature is not None and not self.softmin_temperature > 0:
            raise ToolawareError(
                f"teacher softmin_temperature: got {self.softmin_temperature}; allowed: > 0 or none"
            )
        if not self.noise >= 0:
            raise ToolawareError(f"teacher noise: got {self.noise}; allowed: >= 0")
        if self.closing_tau_s is not None and not self.closing_tau_s > 0:
            raise ToolawareError(f"teacher closing_tau_s: got {self.closing_tau_s}; allowed: > 0 [s] or none")
        if self.scene not in TEACHER_SCENES:
            raise ToolawareError(f"teacher scene: got {self.scene!r}; allowed: {', '.join(TEACHER_SCENES)}")


def teacher_costs(
    step: torch.Tensor,
    d_ik: torch.Tensor,
    bound: torch.Tensor,
    body_now: torch.Tensor,
    tool_now: torch.Tensor,
    body: list[torch.Tensor],
    tool: list[torch.Tensor],
    self_hit: list[torch.Tensor],
    protective: torch.Tensor,
    cfg: TeacherConfig,
    d0_body: torch.Tensor | None = None,
) -> torch.Tensor:
    """Cost (N, K) of candidate steps (N, K, nq) (module docstring, step 3).

    Args:
        step: candidates; d_ik: (N, nq) nominal IK step; bound: (nq,) action bound [rad].
        body_now: (N, C) capsule clearances now; tool_now: (N,) tool margin now [m].
        body, tool, self_hit: per horizon, (N, K, C), (N, K), (N, K) (:meth:`BatchedWorld.clearances_at`).
        protective: (N,) bool, the tool box counts.
        d0_body: (N,) the body d0 per env [m] (:func:`body_clearance`); None: ``cfg.clearance_m``.
    """
    d0 = (torch.full_like(tool_now, cfg.clearance_m) if d0_body is None else d0_body.to(tool_now.dtype))[
        :, None
    ]  # (N, 1)
    d0_t = cfg.clearance_m if cfg.tool_clearance_m is None else cfg.tool_clearance_m
    track = ((step - d_ik[:, None]) / bound).square().sum(-1)
    ref_b = torch.minimum(body_now, d0)[:, None]  # (N, 1, C)
    ref_t = tool_now.clamp(max=d0_t)[:, None]  # (N, 1)
    pen_b = torch.zeros_like(track)
    pen_t = torch.zeros_like(track)
    slack = None  # with the velocity damper: how far each capsule may still close in (N, 1, C)
    loosen: list[float] = []  # ... and the share of it allowed at each horizon
    tau = cfg.approach_tau_s
    if tau is not None:
        if len(cfg.horizons_s) != len(body):
            raise ToolawareError(
                f"teacher costs: got {len(body)} horizons' clearances for {len(cfg.horizons_s)} horizon times"
            )
        slack = (ref_b - cfg.approach_floor_m).clamp(min=0.0)
        loosen = [1.0 - math.exp(-h / tau) for h in cfg.horizons_s]
    for j, (b, t, s) in enumerate(zip(body, tool, self_hit, strict=True)):
        b = torch.where(s[..., None], -d0[:, :, None].expand_as(b), b)
        ref_h = ref_b
        if slack is not None:  # the velocity damper: close in toward the floor, ever slower
            ref_h = ref_b - slack * loosen[j]
        pen_b = pen_b + torch.relu(ref_h - b).square().sum(-1)
        pen_t = pen_t + torch.where(protective[:, None], torch.relu(ref_t - t).square(), torch.zeros_like(t))
    return track + cfg.clearance_weight * (pen_b / d0.square() + pen_t / d0_t**2)


def detour_tracking(
    step: torch.Tensor, d_ik: torch.Tensor, bound: torch.Tensor, progress: torch.Tensor
) -> torch.Tensor:
    """(N, K) the detour tracking term of candidates (N, K, nq) (:attr:`TeacherConfig.detour`):
    ``(1 - clip(p_k / p_0, -1, 1)) |d_ik / bound|^2`` with ``progress`` p (N, K) [m] (candidate 0 the
    nominal step; more progress than it earns nothing more, and backing off costs at most twice what
    holding does, so near the target, where p_0 is tiny, the arm may still back away from an obstacle);
    where the nominal step makes no progress (p_0 <= 1e-6 m: nothing to slide toward) the usual
    ``|(step - d_ik) / bound|^2``."""
    usual = ((step - d_ik[:, None]) / bound).square().sum(-1)
    p0 = progress[:, :1]
    scale = (d_ik / bound).square().sum(-1, keepdim=True)
    ok = p0 > 1e-6
    share = (progress / p0.clamp(min=1e-6)).clamp(-1.0, 1.0)
    return torch.where(ok, (1.0 - share) * scale, usual)


def body_clearance(target_error: torch.Tensor, cfg: TeacherConfig) -> torch.Tensor:
    """(N,) the body d0 [m] at a flange position error (N,) [m]: ``clearance_m``, falling linearly to
    ``clearance_near_m`` at the target within ``near_target_m`` of it (``TeacherConfig.near_target_m``)."""
    far = torch.full_like(target_error, cfg.clearance_m)
    if cfg.near_target_m is None:
        return far
    frac = (target_error / cfg.near_target_m).clamp(0.0, 1.0)
    return cfg.clearance_near_m + (cfg.clearance_m - cfg.clearance_near_m) * frac


def select_step(step: torch.Tensor, cost: torch.Tensor, temperature: float | None) -> torch.Tensor:
    """(N, nq) step from candidates (N, K, nq) and their costs (N, K): the cheapest (``temperature``
    None), or, where candidate 0 (the nominal step) is not the cheapest, the softmin-weighted mean
    ``sum_k softmax(-(cost - min cost) / T)_k step_k``."""
    best = cost.argmin(1)
    chosen = step[torch.arange(step.shape[0], device=step.device), best]
    if temperature is None:
        return chosen
    w = torch.softmax(-(cost - cost.amin(1, keepdim=True)) / temperature, dim=1)
    return torch.where((best == 0)[:, None], chosen, (w[..., None] * step).sum(1))


class SamplingTeacher:
    """The privileged teacher of one batched world (module docstring).

    Args:
        world: a :class:`~toolaware_core.world.BatchedWorld` (``nominal_action``, ``clearances_at``,
            ``chain``, ``dt``), or a :class:`~toolaware_core.policy.perceived_scene.PerceivedScene` of one
            (the same interface, clearances from perception).
        bound: (nq,) the policy's action bound [rad per tick]; candidates stay within it.
        cfg: constants.
    """

    def __init__(self, world: Any, bound: torch.Tensor, cfg: TeacherConfig | None = None) -> None:
        self.world = world
        self.cfg = cfg if cfg is not None else TeacherConfig()
        self.bound = bound.detach().float()
        dev = self.bound.device
        self.q_lower = torch.as_tensor(world.chain.q_lower, dtype=torch.float32, device=dev)
        self.q_upper = torch.as_tensor(world.chain.q_upper, dtype=torch.float32, device=dev)
        self.gen = torch.Generator(device=dev).manual_seed(self.cfg.seed)
        K = self.cfg.candidates
        alpha = torch.linspace(1.0, -0.5, K, device=dev)
        alpha[1] = 0.0  # candidate 1: hold still
        self.alpha = alpha[None, :, None]
        noisy = torch.ones(K, device=dev)
        noisy[:2] = 0.0  # candidates 0 (the nominal step) and 1 (hold) are exact
        self.noisy = noisy[None, :, None]
        self.fixed_noise: torch.Tensor | None = None
        if self.cfg.fixed_candidates:
            nq = int(self.bound.shape[0])
            self.fixed_noise = torch.randn(1, K, nq, generator=self.gen, device=dev)

    def candidates(self, d_ik: torch.Tensor) -> torch.Tensor:
        """(N, K, nq) candidate steps around the nominal IK step d_ik (N, nq), within the bound."""
        N, nq = d_ik.shape
        if self.fixed_noise is not None:
            noise = self.fixed_noise.expand(N, -1, -1)
        else:
            noise = torch.randn(N, self.cfg.candidates, nq, generator=self.gen, device=d_ik.device)
        step = self.alpha * d_ik[:, None] + self.noisy * self.cfg.noise * noise * self.bound
        return torch.maximum(torch.minimum(step, self.bound), -self.bound)

    def _nominal_step(
        self, q: torch.Tensor, q_ik: torch.Tensor | None, target_error: torch.Tensor | None
    ) -> torch.Tensor:
        """(N, nq) the nominal IK step of the state, clipped to the bound."""
        if self.cfg.near_target_m is not None and target_error is None:
            raise ToolawareError(
                "teacher near_target_m: act() and nominal_cost() need the target error (N,) [m]"
            )
        q_ik = self.world.nominal_action() if q_ik is None else q_ik
        return torch.maximum(torch.minimum(q_ik - q, self.bound), -self.bound)

    def costs(
        self,
        q: torch.Tensor,
        mode: torch.Tensor,
        step: torch.Tensor,
        d_ik: torch.Tensor,
        target_error: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(N, K) cost of candidate steps (N, K, nq) from joint positions q (N, nq) (module docstring,
        steps 2-3)."""
        w = self.world
        dt = float(w.dt)
        body_now, tool_now, _ = w.clearances_at(q[:, None])
        bodies, tools, hits = [], [], []
        for h in self.cfg.horizons_s:
            reach = min(h, self.cfg.robot_horizon_s) / dt
            qc = torch.minimum(torch.maximum(q[:, None] + step * reach, self.q_lower), self.q_upper)
            b, t, s = w.clearances_at(qc, ahead_s=h)
            bodies.append(b)
            tools.append(t)
            hits.append(s)
        cost = teacher_costs(
            step, d_ik, self.bound, body_now[:, 0], tool_now[:, 0], bodies, tools, hits,
            mode == MODE_PROTECTIVE, self.cfg,
            None if target_error is None else body_clearance(target_error.to(q.dtype), self.cfg),
        )  # fmt: skip
        if not self.cfg.detour:
            return cost
        track = ((step - d_ik[:, None]) / self.bound).square().sum(-1)
        penalty = cost - track  # the clearance terms
        qn = torch.minimum(torch.maximum(q[:, None] + step, self.q_lower), self.q_upper)
        progress = w.target_error_at(q[:, None]) - w.target_error_at(qn)  # (N, K) [m]
        blocked = penalty[:, :1] > 0
        return torch.where(blocked, penalty + detour_tracking(step, d_ik, self.bound, progress), cost)

    @torch.no_grad()
    def act(
        self,
        q: torch.Tensor,
        mode: torch.Tensor,
        q_ik: torch.Tensor | None = None,
        target_error: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """q_des (N, nq) [rad] for the world's current state (q (N, nq), mode (N,)); ``q_ik``: the world's
        ``nominal_action()`` of this state when the caller has it already (None: computed here);
        ``target_error``: (N,) the flange's distance to its target [m] (needed with ``near_target_m``)."""
        return self.act_and_nominal_cost(q, mode, q_ik, target_error)[0]

    @torch.no_grad()
    def act_and_nominal_cost(
        self,
        q: torch.Tensor,
        mode: torch.Tensor,
        q_ik: torch.Tensor | None = None,
        target_error: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`act`'s q_des (N, nq) and the cost (N,) of its candidate 0, the nominal step itself (what
        :meth:`nominal_cost` computes, from the per-horizon queries of the K candidates)."""
        d_ik = self._nominal_step(q, q_ik, target_error)
        step = self.candidates(d_ik)
        cost = self.costs(q, mode, step, d_ik, target_error)
        chosen = select_step(step, cost, self.cfg.softmin_temperature)
        return torch.minimum(torch.maximum(q + chosen, self.q_lower), self.q_upper), cost[:, 0]

    @torch.no_grad()
    def nominal_cost(
        self,
        q: torch.Tensor,
        mode: torch.Tensor,
        q_ik: torch.Tensor | None = None,
        target_error: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(N,) the cost of the nominal IK step alone (its tracking term is 0, so this is its clearance
        penalty: > 0 where that step would bring a capsule, or in Protective mode the tool box, closer to
        an obstacle than ``min(d0, clearance now)`` within the horizons). Arguments as :meth:`act`; the pose
        now and the step at every horizon go into one clearance query of H + 1 configurations."""
        d_ik = self._nominal_step(q, q_ik, target_error)
        cfg = self.cfg
        dt = float(self.world.dt)
        # the pose now and the step at every horizon in one clearance query (one time per configuration)
        reach = torch.tensor(
            [0.0] + [min(h, cfg.robot_horizon_s) / dt for h in cfg.horizons_s], device=q.device
        )
        ahead = torch.tensor([0.0, *cfg.horizons_s], device=q.device)
        qc = torch.minimum(
            torch.maximum(q[:, None] + d_ik[:, None] * reach[None, :, None], self.q_lower), self.q_upper
        )
        qc[:, 0] = q
        b, t, s = self.world.clearances_at(qc, ahead_s=ahead)
        H = len(cfg.horizons_s)
        return teacher_costs(
            d_ik[:, None], d_ik, self.bound, b[:, 0], t[:, 0],
            [b[:, 1 + i : 2 + i] for i in range(H)], [t[:, 1 + i : 2 + i] for i in range(H)],
            [s[:, 1 + i : 2 + i] for i in range(H)], mode == MODE_PROTECTIVE, cfg,
            None if target_error is None else body_clearance(target_error.to(q.dtype), cfg),
        )[:, 0]  # fmt: skip


__all__ = [
    "TEACHER_SCENES",
    "SamplingTeacher",
    "TeacherConfig",
    "body_clearance",
    "detour_tracking",
    "select_step",
    "teacher_costs",
]
