"""Typed configurations of the perception model and of its training.

``PerceptionConfig`` is the architecture (stored in every bundle, so a bundle rebuilds its model);
``PerceptionTrainConfig`` is the joint training of the encoder-decoder and the two safety critics.
Both are frozen; derive variants with :func:`dataclasses.replace` or the ``smoke`` / ``full`` presets.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from toolaware_core.errors import ToolawareError


class PerceptionConfigError(ToolawareError, ValueError):
    """A perception or training configuration field is out of range or unknown."""

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field}: got {value!r}; allowed: {allowed}")


def _from_dict(cls: Any, d: dict[str, Any]) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise PerceptionConfigError(str(unknown), "unknown", f"fields of {cls.__name__}: {sorted(names)}")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return cls(**kw)


@dataclass(frozen=True)
class PerceptionConfig:
    """Architecture of :class:`~toolaware_core.perception.model.PerceptionModel`."""

    latent_dim: int = 128
    """Size L of the latent vector (the policy's scene input)."""
    enc_channels: tuple[int, int, int] = (8, 16, 16)
    """Output channels of the three 3D conv layers (strides 2, 2, 1; kernel 3)."""
    mlp_hidden: int = 128
    """Hidden width of the MLP that maps conv features + proprioception to the latent."""
    dec_channels: int = 8
    """Channels of the coarse (quarter-resolution) grid decoded from the latent."""
    cell_hidden: int = 16
    """Hidden width of the per-cell 1x1x1 head that gives the occupancy logit of every voxel."""
    critic_hidden: int = 64
    """Hidden width of the safety-critic MLP (latent -> [V_body, V_tool] logits)."""
    self_distance: bool = True
    """Add a third input channel: each voxel's distance to the robot capsules and the tool box,
    computed from the joint positions and tool box in the proprioception (the paper's "joint states
    help filter out the robot's own body", made explicit)."""
    self_distance_clip_m: float = 0.15
    """Distances are clipped to [0, this] and scaled to [0, 1] [m]."""
    occ_prior: float = 0.05
    """Initial occupancy probability (bias of the last layer), so the untrained memory is near empty."""
    critic_proximity: bool = True
    """Give the critic explicit proximity features besides the latent: for each radius of
    ``proximity_radii_m``, the largest predicted occupancy among the cells within that distance of the
    robot body, and the same for the tool box (needs ``self_distance``). Bundles written before this
    field existed load with it off."""
    proximity_radii_m: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3)
    """Radii of the proximity features [m] (increasing)."""
    critic_measured: bool = True
    """Also give the critic *measured* proximity: for each radius of ``measured_radii_m``, whether any
    cell of the current input voxels lies between ``measured_inner_m`` and that radius from the body
    (and the same for the tool box). Cells that far out hold no robot or tool points, so this needs no
    filtering, and it sees an obstacle next to the arm where the predicted occupancy (which removes
    robot and tool) tends to erase it. Needs ``critic_proximity``. Bundles written before this field
    existed load with it off."""
    measured_inner_m: float = 0.055
    """Inner radius of the measured shell [m]: half a cell diagonal (4.3 cm at 5 cm) plus 1 cm of
    sensor noise; a cell whose centre is farther from the body holds none of the body's points."""
    measured_radii_m: tuple[float, ...] = (0.1, 0.2)
    """Outer radii of the measured-proximity features [m] (increasing, above ``measured_inner_m``)."""
    critic_motion: bool = False
    """Also give the critic *motion* features (:mod:`~toolaware_core.perception.motion`): the distance
    from the current body and tool box to the nearest predicted-occupied cell beyond the measured shell
    now and to the same cells of ``motion_lag_ticks`` ago (so obstacle motion shows as a change), and
    the arm's joint displacement over that lag. The caller keeps the older cells
    (:class:`~toolaware_core.perception.motion.CellHistory`). Needs ``critic_measured``. Bundles written
    before this field existed load with it off."""
    critic_path: bool = False
    """Also give the critic the *path look-ahead* (:mod:`~toolaware_core.perception.path_lookahead`):
    ``path_steps`` poses of the nominal IK's coarse future path toward the target (from the proprio
    vector), and at each the distance of the body and of the tool box to the nearest cell predicted
    occupied beyond the measured shell, for this tick's prediction and for the memory input (2 x 2 x
    ``path_steps`` features). Needs ``critic_measured``. Bundles written before this field existed load
    with it off."""
    path_steps: int = 5
    """Poses of the path look-ahead."""
    path_stride_ticks: int = 5
    """Control ticks per path step (5 x 5 ticks = 0.5 s at 50 Hz, the critic label's horizon)."""
    path_clip_m: float = 0.3
    """Path look-ahead distances are clipped at this and divided by it [m]."""
    path_target_motion: bool = False
    """Move the path look-ahead's target along the target's velocity: path step k steers toward where a
    target moving at its present velocity will be at the end of that step, not toward where it is now.
    A streamed waypoint that sweeps (the paper's dynamic test: 0.25 m/s, 12.5 cm in the label's 0.5 s)
    then shows the arm's path into an obstacle ahead of it, which a path toward the present waypoint
    (1-2 cm ahead of the flange) cannot. The model then takes the target velocity as an input
    (``PerceptionModel.forward``'s ``target_velocity``; the world's ``WorldObs.target_velocity``, the
    runtime's finite difference of its targets, both ``features.target_velocity``). Needs
    ``critic_path``."""
    critic_near_points: bool = False
    """Also give the critic the *near points*' clearance: the distance of the body and of the tool box to
    the nearest of the cloud's obstacle returns next to the robot (robot, tool and fixture points removed
    at point level with the robot model, speckle filtered: :mod:`~toolaware_core.perception.near_points`)
    at the current pose and, with ``critic_path``, at each path pose, clipped at ``path_clip_m`` and
    divided by it (2 (1 + ``path_steps``) features, or 2). The cells within 5.5 cm of the arm, where its
    own returns fall, are left out of every cell feature and the decoder clears obstacle cells there
    with the robot's; these points are measured to about a centimetre inside that shell. The model then
    takes them as an input (``forward``'s ``near_points``, (N, P, 3) world frame, rows of inf = none; the
    world's ``WorldObs.near_points`` with ``WorldConfig.near_points`` on, the controller's from the
    cloud). Needs ``critic_measured``. Bundles written before this field existed load with it off."""
    near_points_memory: bool = False
    """Feed the near-point features a memory of the near points (:mod:`~toolaware_core.perception.
    near_memory`): earlier frames' points stay while their voxel is not seen now (the arm or something
    else hides them), they are off the arm, and younger than ``near_memory_ticks``; the ``near_memory_count``
    nearest to the arm. The caller keeps the memory (``NearPointMemory.for_model``). Needs
    ``critic_near_points``."""
    near_memory_count: int = 64
    """Points the near-point memory keeps and the model reads per env."""
    near_memory_ticks: int = 50
    """Age at which a remembered near point is dropped [control ticks] (50 = 1 s at 50 Hz)."""
    visibility_input: bool = False
    """Let the decoder's per-cell head read which cells the cameras saw this frame: the input grid is
    then an observation grid (1 = a return, 0 = seen free, ``UNSEEN`` = -1 = not seen; the batched
    world gives it, the runtime controller builds it with :mod:`~toolaware_core.perception.visibility`),
    so the head can clear a remembered cell that is
    seen free and keep one that is hidden. The encoder still reads the occupancy (the grid clamped at
    0), so the latent of a warm-started model is unchanged. Bundles written before this field existed
    load with it off."""
    memory_hold: bool = False
    """Keep in the memory input each cell's prediction from the last frame that saw it, instead of the
    whole previous prediction (:mod:`~toolaware_core.perception.memory`): hidden cells stop feeding the
    model's own guesses back. Every caller updates the memory with ``memory.next_memory``. Bundles
    written before this field existed load with it off."""
    motion_lag_ticks: int = 10
    """Age of the older cells of the motion features [control ticks] (10 = 0.2 s at 50 Hz)."""
    motion_clip_m: float = 0.5
    """Motion-feature distances are clipped at this and divided by it [m]."""

    def __post_init__(self) -> None:
        for name in ("latent_dim", "mlp_hidden", "dec_channels", "cell_hidden", "critic_hidden"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise PerceptionConfigError(name, v, "a positive integer")
        if len(self.enc_channels) != 3 or any(int(c) != c or c < 1 for c in self.enc_channels):
            raise PerceptionConfigError("enc_channels", self.enc_channels, "three positive integers")
        if not self.self_distance_clip_m > 0:
            raise PerceptionConfigError("self_distance_clip_m", self.self_distance_clip_m, "> 0 m")
        if not 0.0 < self.occ_prior < 1.0:
            raise PerceptionConfigError("occ_prior", self.occ_prior, "a probability in (0, 1)")
        r = self.proximity_radii_m
        if not r or any(not (math.isfinite(x) and x > 0) for x in r) or list(r) != sorted(r):
            raise PerceptionConfigError("proximity_radii_m", r, "increasing radii > 0 m (at least one)")
        if not (math.isfinite(self.measured_inner_m) and self.measured_inner_m >= 0):
            raise PerceptionConfigError("measured_inner_m", self.measured_inner_m, "a distance >= 0 m")
        m = self.measured_radii_m
        if (
            not m
            or any(not (math.isfinite(x) and x > self.measured_inner_m) for x in m)
            or list(m) != sorted(m)
        ):
            raise PerceptionConfigError(
                "measured_radii_m", m, f"increasing radii > measured_inner_m ({self.measured_inner_m} m)"
            )

        if int(self.motion_lag_ticks) != self.motion_lag_ticks or self.motion_lag_ticks < 1:
            raise PerceptionConfigError("motion_lag_ticks", self.motion_lag_ticks, "a positive integer")
        if not (math.isfinite(self.motion_clip_m) and self.motion_clip_m > self.measured_inner_m):
            raise PerceptionConfigError(
                "motion_clip_m",
                self.motion_clip_m,
                f"a distance > measured_inner_m ({self.measured_inner_m} m)",
            )
        for name in ("path_steps", "path_stride_ticks"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise PerceptionConfigError(name, v, "a positive integer")
        if not (math.isfinite(self.path_clip_m) and self.path_clip_m > self.measured_inner_m):
            raise PerceptionConfigError(
                "path_clip_m", self.path_clip_m, f"a distance > measured_inner_m ({self.measured_inner_m} m)"
            )
        if self.critic_path and not (self.critic_measured and self.critic_proximity):
            raise PerceptionConfigError("critic_path", True, "with critic_measured and critic_proximity on")
        if self.critic_near_points and not (self.critic_measured and self.critic_proximity):
            raise PerceptionConfigError(
                "critic_near_points", True, "with critic_measured and critic_proximity on"
            )
        if self.near_points_memory and not self.critic_near_points:
            raise PerceptionConfigError("near_points_memory", True, "with critic_near_points on")
        for name in ("near_memory_count", "near_memory_ticks"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise PerceptionConfigError(name, v, "a positive integer")
        if self.path_target_motion and not self.critic_path:
            raise PerceptionConfigError("path_target_motion", True, "with critic_path on")
        if self.critic_motion and not (self.critic_measured and self.critic_proximity):
            raise PerceptionConfigError("critic_motion", True, "with critic_measured and critic_proximity on")

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (stored in bundles)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PerceptionConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error that names them.

        A dict without ``critic_proximity``, ``critic_measured``, ``visibility_input`` or ``memory_hold``
        (a bundle from before the field) gets it off, so its weights fit the model that is built and it
        runs as it was measured."""
        for name in ("critic_proximity", "critic_measured", "visibility_input", "memory_hold"):
            if name not in d:
                d = {**d, name: False}
        return _from_dict(cls, d)  # type: ignore[no-any-return]


@dataclass(frozen=True)
class PerceptionTrainConfig:
    """Joint training of occupancy decoder and safety critics on nominal-controller rollouts."""

    num_envs: int = 1024
    """Parallel environments of the batched world."""
    rollout_steps: int = 16
    """Control ticks collected per iteration and environment (the model's own prediction is fed back
    as memory at every tick, so training sees the memory it will see at run time)."""
    updates_per_iter: int = 8
    """Fewest gradient steps per collected rollout."""
    max_updates_per_iter: int = 32
    """Most gradient steps per collected rollout."""
    update_time_ratio: float = 1.0
    """After the fewest steps, keep stepping while the update time is below this multiple of the
    rollout's collection time (adapts the data reuse to where the time goes; capped above)."""
    minibatch: int = 2048
    """Samples per gradient step."""
    lr: float = 1e-3
    """Adam learning rate."""
    weight_decay: float = 0.0
    """Adam weight decay."""
    grad_clip: float = 1.0
    """Gradient-norm clip."""
    gamma: float = 0.96
    """Safety-critic discount per 50 Hz tick: effective horizon 1 / (1 - gamma) = 25 ticks = 0.5 s."""
    target_tau: float = 0.05
    """Polyak rate of the critic target network per gradient step."""
    critic_weight: float = 1.0
    """Weight of the two critic BCE losses against the occupancy loss."""
    occ_pos_weight_max: float = 10.0
    """Occupied cells are weighted sqrt(#free / #occupied) of the batch, at most this. A weight w > 1
    moves the decision p > 0.5 to a true probability of 1 / (1 + w): more cells predicted occupied."""
    occ_occluded_pos_weight: float | None = None
    """The weight of the occupied cells among those seen earlier in the episode but not now (None: the
    batch's weight above). The IoU-optimal threshold is lower where the prediction is less certain, as
    it is on the cells only the memory knows, so they may take a larger weight than the visible ones
    (measured in session 9, docs/perception.md: 4, with ``occ_pos_weight_max`` 0.7, still lowered the
    occluded IoU, by 0.015999, while the visible IoU rose by 0.014294; 8, with 1.0, lowered both)."""
    occ_near_pos_weight: float | None = None
    """The class weight of the occupied cells within ``occ_near_m`` of the robot body or the tool box (None:
    the batch's weight; where a cell is also remembered, the larger of this and
    ``occ_occluded_pos_weight``). A recall term where it matters: the obstacle cells next to the arm are
    what the guard and the critic act on, and a decoder that learns to clear the robot's own cells
    (``occ_self_weight``) also clears obstacle cells there (sessions 17 and 18, docs/perception.md). Needs
    a model with ``PerceptionConfig.self_distance``."""
    occ_near_m: float = 0.2
    """The band of ``occ_near_pos_weight`` [m], measured from the robot's capsules and the tool box."""
    occ_self_weight: float = 1.0
    """Weight of the occupancy BCE on the cells within half a cell diagonal of the robot body or the
    tool box, where their own points fall: there robot and obstacle points mix, and the decoder must
    clear the one (``robot_tool_false_positive_rate``) and keep the other (an obstacle touching the
    arm); 1 = unweighted."""
    occ_occluded_weight: float = 1.0
    """Weight of the occupancy BCE on the cells seen earlier in the episode but not in the current frame
    (only the memory can know them; ``iou_occluded_seen``); it multiplies ``occ_self_weight`` where
    both apply; 1 = unweighted."""
    critic_only: bool = False
    """Train only the critic head (encoder, decoder and memory frozen). The latent does not change, so a
    policy trained on it stays valid: a critic's value scale (e.g. another ``gamma``) can be retrained
    without retraining the policy (``--init-from`` a bundle with a policy keeps that policy)."""
    heads_only: bool = False
    """Train the occupancy decoder and the critic head; the encoder (conv layers and MLP) is frozen, so
    the latent, and a policy trained on it, stay valid (``--init-from`` a bundle with a policy keeps that
    policy). For a new occupancy label or decoder objective without retraining the policy."""
    memory_dropout: float = 0.05
    """Probability per episode tick that the memory input is replaced by zeros (robustness to resets)."""
    stagger_episodes: bool = True
    """Cut every env's first episode to a random length (uniform 1 .. 500 ticks,
    ``BatchedWorld.stagger_time_limits``), so the envs of the rollouts do not all start, and keep
    restarting, their episodes together: else every iteration's samples come from the same 16-tick window
    of episode time, a batch of empty memories every 10 s (session 20). A cut episode ends as a time-out;
    the fitted-value targets treat every time-out as the end of the episode, as the held-out label does."""
    budget_minutes: float = 4.0
    """Wall-clock budget of the whole run [min] (training stops, evaluates and saves when it is spent)."""
    max_iters: int = 100_000
    """Upper bound on iterations (the budget usually ends training first)."""
    checkpoint_every_s: float = 60.0
    """Seconds between checkpoints."""
    log_every: int = 5
    """Iterations between TensorBoard / progress logs."""
    eval_envs: int = 256
    """Environments of the held-out evaluation after training (as ``toolaware eval perception``: about
    350 episodes; with 32, about 38, the AUROCs rest on about ten collision episodes)."""
    eval_steps: int = 300
    """Ticks of the held-out evaluation (6 s at 50 Hz)."""
    seed: int = 0
    """Seed of the training world and of the weights (evaluation uses other seeds)."""

    def __post_init__(self) -> None:
        for name in (
            "num_envs",
            "rollout_steps",
            "updates_per_iter",
            "max_updates_per_iter",
            "minibatch",
            "max_iters",
            "log_every",
        ):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise PerceptionConfigError(name, v, "a positive integer")
        if not 0.0 < self.gamma < 1.0:
            raise PerceptionConfigError("gamma", self.gamma, "a discount in (0, 1)")
        if not 0.0 < self.target_tau <= 1.0:
            raise PerceptionConfigError("target_tau", self.target_tau, "a rate in (0, 1]")
        positive = (
            "lr", "budget_minutes", "checkpoint_every_s", "occ_pos_weight_max", "occ_self_weight",
            "occ_occluded_weight", "occ_near_m",
        )  # fmt: skip
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise PerceptionConfigError(name, v, "a finite number > 0")
        for name in ("occ_occluded_pos_weight", "occ_near_pos_weight"):
            w = getattr(self, name)
            if w is not None and not (math.isfinite(w) and w > 0):
                raise PerceptionConfigError(name, w, "a finite number > 0, or none")
        if self.critic_only and self.heads_only:
            raise PerceptionConfigError("critic_only", True, "critic_only or heads_only, not both")
        if self.max_updates_per_iter < self.updates_per_iter:
            raise PerceptionConfigError(
                "max_updates_per_iter",
                self.max_updates_per_iter,
                f">= updates_per_iter ({self.updates_per_iter})",
            )
        if not (math.isfinite(self.update_time_ratio) and self.update_time_ratio >= 0):
            raise PerceptionConfigError("update_time_ratio", self.update_time_ratio, "a finite number >= 0")
        if not 0.0 <= self.memory_dropout < 1.0:
            raise PerceptionConfigError("memory_dropout", self.memory_dropout, "a probability in [0, 1)")

    @property
    def horizon_s(self) -> float:
        """Effective critic horizon 1 / (1 - gamma) ticks at 50 Hz [s]."""
        return 1.0 / (1.0 - self.gamma) / 50.0

    @classmethod
    def smoke(cls, **overrides: Any) -> PerceptionTrainConfig:
        """Small CPU configuration for ``--smoke`` (a few minutes on 2 cores)."""
        base: dict[str, Any] = dict(
            num_envs=16,
            rollout_steps=8,
            updates_per_iter=4,
            max_updates_per_iter=16,
            minibatch=64,
            budget_minutes=2.0,
            checkpoint_every_s=30.0,
            log_every=2,
            eval_envs=4,
            eval_steps=60,
        )
        base.update(overrides)
        return cls(**base)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (stored in checkpoints and bundles)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PerceptionTrainConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error that names them."""
        return _from_dict(cls, d)  # type: ignore[no-any-return]
