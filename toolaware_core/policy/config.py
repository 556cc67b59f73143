"""One typed, frozen configuration of P3O policy training (every hyperparameter, documented).

Defaults are the full GPU run on the default workcell; :meth:`P3OConfig.smoke` derives the small CPU
configuration used by ``--smoke``. Use :func:`dataclasses.replace` to change a field.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from toolaware_core.errors import ToolawareError
from toolaware_core.policy.inputs import check_inputs
from toolaware_core.policy.teacher import TeacherConfig
from toolaware_core.world.costs import COST_NAMES  # the world's cost columns, one definition

__all__ = ["COST_NAMES", "P3OConfig", "PolicyConfigError"]


class PolicyConfigError(ToolawareError, ValueError):
    """A policy-training configuration value is out of range."""

    def __init__(self, field_name: str, value: object, allowed: str) -> None:
        self.field = field_name
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field_name}: got {value!r}; allowed: {allowed}")


@dataclass(frozen=True)
class P3OConfig:
    """Hyperparameters of P3O (Zhang et al. 2022) on the batched world."""

    # --- rollout -------------------------------------------------------------------------------
    num_envs: int = 4096
    """Parallel environments N of the batched world."""
    num_steps: int = 32
    """Control ticks T per environment per rollout (buffers are shaped (T, N, ...))."""
    max_iterations: int = 100_000
    """Upper bound on P3O iterations (one rollout + one update each); the time budget usually ends first."""
    budget_minutes: float = 8.0
    """Wall-clock budget of the policy phase [min]; training stops at the first iteration past it."""

    # --- discounting -----------------------------------------------------------------------------
    gamma: float = 0.99
    """Discount factor of rewards and costs (horizon 1 / (1 - gamma) = 100 ticks = 2 s at 50 Hz)."""
    lam: float = 0.95
    """GAE lambda, for the reward and for each cost."""

    # --- P3O loss ------------------------------------------------------------------------------
    clip: float = 0.2
    """PPO ratio clip epsilon, for the reward and the cost surrogates."""
    cost_limits: tuple[float, float, float, float] = (0.002, 0.002, 0.01, 0.01)
    """Per-cost limit as an allowed rate per tick, d_i (1 - gamma); order COST_NAMES. The paper's J_Ci <= eps_i
    with eps_i = rate_i / (1 - gamma)."""
    kappa_init: float = 1.0
    """Penalty weight kappa_i of every cost at iteration 0."""
    kappa_max: float = 20.0
    """Largest penalty weight reached by the schedule."""
    kappa_growth: float = 1.02
    """Geometric kappa schedule: kappa_i(k) = min(kappa_max, kappa_init * kappa_growth ** k)."""
    value_coef: float = 1.0
    """Weight of the reward-critic MSE loss."""
    cost_value_coef: float = 1.0
    """Weight of the cost-critic MSE loss (summed over the four heads)."""
    entropy_coef: float = 0.003
    """Weight of the entropy bonus."""
    imitation_coef: float = 1.0
    """Warm start: weight of an MSE loss pulling the policy mean toward the nominal differential-IK residual,
    decayed linearly to 0 over ``imitation_iterations`` (0 disables it; pure P3O after the warm start)."""
    imitation_iterations: int = 40
    """Iterations over which the imitation weight decays to 0."""
    imitation_target: str = "nominal"
    """What the imitation term pulls toward: ``"nominal"`` (the nominal differential-IK residual) or
    ``"teacher"`` (the privileged sampling teacher's action, :mod:`toolaware_core.policy.teacher`: the IK
    step unless it closes in on an obstacle), labelled on the student's own rollouts (DAgger)."""
    rl_loss_weight: float = 1.0
    """Weight of the P3O policy terms (surrogates, cost penalties, entropy bonus). 0 = pure distillation:
    the imitation weight then stays at ``imitation_coef`` (no decay) and the value critics keep training,
    so a later P3O run (``--init-from``) starts from the distilled policy."""
    imitation_evasion_weight: float = 0.0
    """Teacher target only: extra weight of the imitation error on the ticks where the teacher's step
    departs from the nominal IK step (it evades); each sample weighs ``1 + imitation_evasion_weight``
    there and 1 elsewhere, and the loss is the weighted mean. 0 = the plain mean (the evasive ticks are a
    small share, so the plain mean is dominated by tracking)."""
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    """Constants of the teacher (``imitation_target = "teacher"``)."""
    rollout_guard_cost: float | None = None
    """Distillation only (``rl_loss_weight = 0``, teacher target): the rollouts execute the guarded switch
    of the evaluation (``eval policy --guarded``) instead of the student's action: the IK branch
    (:func:`~toolaware_core.policy.switch.switch_command`) wherever the teacher's cost of the nominal step
    is at most this, the student's action elsewhere; the labels stay the teacher's everywhere. The student
    then learns in the states the guarded switch visits. None: the student's action on every tick."""
    rollout_switch: bool = False
    """The rollouts execute the critic switch of ``ours`` (``eval policy``'s controller): where the frozen
    perception's V (``max(V_body, V_tool)`` in Protective mode, ``V_body`` in Engage) is below
    ``switch_threshold``, the IK refinement seeded by the policy's action
    (:func:`~toolaware_core.policy.switch.switch_command`), elsewhere the action itself. The policy terms
    of the loss (the reward and cost surrogates, the entropy bonus, the KL of the adaptive learning rate)
    count only the ticks where the action was executed; the reward and cost critics learn on every tick,
    so their advantages are those of the switched system. The policy then learns where it acts at run
    time: next to the obstacles, where the critic fires. False: the policy acts on every tick."""
    stagger_episodes: bool = True
    """Start training (and every resume) with the world's first episodes cut to random lengths
    (:meth:`~toolaware_core.world.BatchedWorld.stagger_time_limits`), so the envs' resets spread over
    the 10 s episode instead of arriving together every 500 ticks. False: every episode runs the full
    limit from a common start (the schedule of sessions 1-18)."""

    # --- optimisation --------------------------------------------------------------------------
    learning_rate: float = 3e-4
    """Initial Adam learning rate (adapted by KL when ``desired_kl`` > 0)."""
    desired_kl: float = 0.01
    """Adaptive learning rate target KL (rsl_rl rule: lr / 1.5 above 2 x, lr x 1.5 below half); 0 = fixed."""
    max_learning_rate: float = 1e-3
    """Upper bound of the adaptive learning rate (the smoke run showed lr at 1e-2 undoing the warm start)."""
    num_epochs: int = 5
    """Passes over each rollout."""
    num_minibatches: int = 4
    """Minibatches per epoch (mb_size = T * N / num_minibatches)."""
    max_grad_norm: float = 1.0
    """Gradient norm clip."""

    # --- networks ------------------------------------------------------------------------------
    actor_hidden: tuple[int, ...] = (256, 256, 128)
    """Hidden layer widths of the actor MLP (ELU)."""
    critic_hidden: tuple[int, ...] = (256, 256, 128)
    """Hidden layer widths of the shared critic trunk (ELU); reward head + one head per cost."""
    init_std: float = 0.3
    """Initial standard deviation of the Gaussian policy, in normalized action units."""
    policy_inputs: tuple[str, ...] = ("ik_step", "clearance")
    """Optional observation inputs of the actor and critics (:mod:`toolaware_core.policy.inputs`): the
    nominal IK step and the perceived clearances; ``()`` = the paper's observation only (the session-2
    shipped policy). Recorded in the bundle."""
    action_scale: float = 0.95
    """Bound of the joint-position residual as a fraction of one tick at the allowed joint speed:
    |a_j| <= action_scale * joint_speed_fraction * dq_max_j * dt [rad]."""

    # --- runtime switch (used by evaluation and optionally during rollouts) ---------------------
    switch_threshold: float = 0.8
    """Safety-critic value below which the IK refinement takes over (paper: 0.8)."""
    ik_iterations: int = 3
    """Gauss-Newton iterations of the batched IK refinement."""

    # --- bookkeeping ---------------------------------------------------------------------------
    seed: int = 0
    """Seed of the world, the networks and the sampling."""
    save_interval: int = 20
    """Write a checkpoint every this many iterations (and at the end)."""
    log_interval: int = 1
    """Write TensorBoard scalars and a PROGRESS line every this many iterations."""

    extra: dict[str, float] = field(default_factory=dict)
    """Free-form numbers recorded with the run (not used by the algorithm)."""

    def __post_init__(self) -> None:
        for name in (
            "num_envs",
            "num_steps",
            "max_iterations",
            "num_epochs",
            "num_minibatches",
            "ik_iterations",
        ):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise PolicyConfigError(name, v, "an integer >= 1")
        if (self.num_envs * self.num_steps) % self.num_minibatches != 0:
            raise PolicyConfigError(
                "num_minibatches", self.num_minibatches, "a divisor of num_envs * num_steps"
            )
        for name in ("gamma", "lam"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0 and not (name == "lam" and v == 1.0):
                raise PolicyConfigError(name, v, "a value in (0, 1)")
        if not 0.0 < self.clip < 1.0:
            raise PolicyConfigError("clip", self.clip, "a value in (0, 1)")
        if self.imitation_target not in ("nominal", "teacher"):
            raise PolicyConfigError("imitation_target", self.imitation_target, '"nominal" or "teacher"')
        if not self.rl_loss_weight >= 0:
            raise PolicyConfigError("rl_loss_weight", self.rl_loss_weight, ">= 0")
        if len(self.cost_limits) != len(COST_NAMES) or any(d < 0 for d in self.cost_limits):
            raise PolicyConfigError("cost_limits", self.cost_limits, f"{len(COST_NAMES)} rates >= 0")
        if self.kappa_init <= 0 or self.kappa_max < self.kappa_init:
            raise PolicyConfigError(
                "kappa_init", (self.kappa_init, self.kappa_max), "0 < kappa_init <= kappa_max"
            )
        if self.kappa_growth < 1.0:
            raise PolicyConfigError("kappa_growth", self.kappa_growth, ">= 1")
        for name in (
            "learning_rate",
            "max_learning_rate",
            "init_std",
            "action_scale",
            "max_grad_norm",
            "budget_minutes",
        ):
            v = getattr(self, name)
            if not v > 0:
                raise PolicyConfigError(name, v, "> 0")
        for name in (
            "value_coef", "cost_value_coef", "entropy_coef", "imitation_coef", "imitation_evasion_weight",
            "desired_kl",
        ):  # fmt: skip
            v = getattr(self, name)
            if not v >= 0:  # NaN refused too
                raise PolicyConfigError(name, v, ">= 0")
        check_inputs(self.policy_inputs)
        if self.rollout_guard_cost is not None:
            if not self.rollout_guard_cost >= 0:
                raise PolicyConfigError("rollout_guard_cost", self.rollout_guard_cost, ">= 0 or none")
            if self.imitation_target != "teacher" or self.rl_loss_weight != 0:
                raise PolicyConfigError(
                    "rollout_guard_cost", self.rollout_guard_cost,
                    "none unless distilling from the teacher (imitation_target teacher, rl_loss_weight 0)",
                )  # fmt: skip
        if self.rollout_switch and self.rollout_guard_cost is not None:
            raise PolicyConfigError(
                "rollout_switch",
                self.rollout_switch,
                "False when rollout_guard_cost is set (one executes the rollouts)",
            )
        if not 0.0 < self.switch_threshold < 1.0:
            raise PolicyConfigError("switch_threshold", self.switch_threshold, "a value in (0, 1)")

    @property
    def batch_size(self) -> int:
        """Samples per rollout, T * N."""
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        """Samples per minibatch."""
        return self.batch_size // self.num_minibatches

    @classmethod
    def smoke(cls, **overrides: object) -> P3OConfig:
        """Small CPU configuration for ``--smoke`` (a few minutes on 2 cores)."""
        base: dict[str, object] = dict(
            num_envs=64,
            num_steps=32,
            budget_minutes=4.0,
            actor_hidden=(128, 128),
            critic_hidden=(128, 128),
            num_minibatches=2,
            num_epochs=4,
            imitation_iterations=15,
            save_interval=10,
        )
        base.update(overrides)
        return cls(**base)  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, object]:
        """Plain-data form (stored in checkpoints and bundles)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> P3OConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error that names them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise PolicyConfigError(str(unknown), "unknown", f"fields of P3OConfig: {sorted(names)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        kw.setdefault("policy_inputs", ())  # recorded before the inputs existed: the paper's observation
        t = kw.get("teacher")
        if isinstance(t, dict):
            tk: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in t.items()}
            kw["teacher"] = TeacherConfig(**tk)
        return cls(**kw)  # type: ignore[arg-type]
