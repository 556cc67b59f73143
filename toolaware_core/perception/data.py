"""Training data: rollouts of the nominal controller in the batched world, generated on the fly.

The nominal controller (the world's batched differential IK toward random targets, both modes, random
tools, static and moving obstacles) drives every environment. At every tick the perception model runs
on the current observation with its own previous prediction as memory, exactly as at run time, so the
memory inputs of the training data are the model's own (closed-loop) predictions (with
``memory_hold``: each cell's prediction from the last frame that saw it, ``memory.next_memory``); the
memory is reset to zeros when an episode starts. A rollout of T ticks is kept on the world's device as a
:class:`RolloutBatch` and used for a few gradient steps before the next one is collected.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch

from toolaware_core.perception.memory import memory_holds, next_memory
from toolaware_core.perception.motion import CellHistory, perceive
from toolaware_core.perception.near_memory import NearPointMemory
from toolaware_core.perception.near_points import require_near_points

if TYPE_CHECKING:
    from toolaware_core.perception.model import PerceptionModel

BODY, TOOL = 0, 1
"""Columns of the critic costs: body collision and tool-region violation (COST_NAMES 0 and 1)."""


@dataclass
class RolloutBatch:
    """T ticks of N environments (tick-major). Grids are (T, N, nx, ny, nz).

    Observation tensors have T + 1 ticks: the last one is only the bootstrap state of the critic
    targets of tick T - 1.
    """

    voxels: torch.Tensor
    """(T + 1, N, nx, ny, nz) int8 observation grid (robot and tool included): 1 = a return, 0 = seen
    free, -1 = not seen this frame (``WorldObs.voxels``)."""
    memory: torch.Tensor
    """(T + 1, N, nx, ny, nz) float16 previous occupancy prediction fed to the model."""
    proprio: torch.Tensor
    """(T + 1, N, P) float32 proprioception."""
    occupancy: torch.Tensor
    """(T, N, nx, ny, nz) bool obstacle + table label (ESDF < res * sqrt(3) / 2)."""
    visible: torch.Tensor
    """(T, N, nx, ny, nz) bool cells seen in the current frame."""
    state_cost: torch.Tensor
    """(T, N, 2) float {0, 1} cost of each recorded state (body, tool); 0 right after a reset."""
    step_cost: torch.Tensor
    """(T, N, 2) cost of the state the step from tick t reached."""
    done: torch.Tensor
    """(T, N) bool: the step from tick t ended the episode."""
    mode: torch.Tensor
    """(T, N) float interaction mode of tick t (MODE_ENGAGE / MODE_PROTECTIVE)."""
    occluded_seen: torch.Tensor
    """(T, N, nx, ny, nz) bool cells seen earlier in the episode but not in the current frame (what
    only the memory can know; ``iou_occluded_seen`` is measured on them)."""
    critic_input: torch.Tensor | None = None
    """(T + 1, N, F) float32 critic-head inputs of the model that collected (``PerceptionOutput.
    critic_input``) when asked for: enough for critic-only training, whose encoder does not change."""
    lagged: torch.Tensor | None = None
    """(T + 1, N, M) int8 lagged cells fed to the model (:meth:`~toolaware_core.perception.motion.
    CellHistory.lagged`: 1 / 0, -1 = no frame that old) when it has motion features, else None."""

    target_velocity: torch.Tensor | None = None
    """(T + 1, N, 3) float32 target velocity fed to the model (``WorldObs.target_velocity``) when its path
    look-ahead moves the target (``PerceptionConfig.path_target_motion``), else None."""

    def lagged_at(self, t: torch.Tensor, n: torch.Tensor) -> torch.Tensor | None:
        """(B, M) float lagged cells of samples (t, n), or None."""
        return None if self.lagged is None else self.lagged[t, n].float()

    near_points: torch.Tensor | None = None
    """(T + 1, N, K, 3) float32 near points fed to the model (``WorldObs.near_points``, world frame, rows of
    inf = none) when it reads them (``PerceptionConfig.critic_near_points``), else None."""

    def near_points_at(self, t: torch.Tensor, n: torch.Tensor) -> torch.Tensor | None:
        """(B, K, 3) near points of samples (t, n), or None."""
        return None if self.near_points is None else self.near_points[t, n]

    def target_velocity_at(self, t: torch.Tensor, n: torch.Tensor) -> torch.Tensor | None:
        """(B, 3) target velocity of samples (t, n), or None."""
        return None if self.target_velocity is None else self.target_velocity[t, n]

    @property
    def num_ticks(self) -> int:
        """T."""
        return int(self.occupancy.shape[0])

    @property
    def num_envs(self) -> int:
        """N."""
        return int(self.occupancy.shape[1])


class NominalRollouts:
    """Collects :class:`RolloutBatch` es from a batched world under the nominal controller.

    Args:
        world: a ``BatchedWorld`` (docs/interfaces.md, "Batched world").
        memory_dropout: probability per env and tick that the memory fed to the model is zeros.
        seed: seed of the memory-dropout draws and of the staggered episode lengths.
        stagger: cut every env's first episode to a random length after the reset
            (``PerceptionTrainConfig.stagger_episodes``), drawn from this object's generator.
    """

    def __init__(self, world: Any, memory_dropout: float = 0.0, seed: int = 0, stagger: bool = False) -> None:
        self.world = world
        self.memory_dropout = float(memory_dropout)
        self.gen = torch.Generator(device="cpu").manual_seed(int(seed))
        self.obs = world.reset()
        if stagger:
            world.stagger_time_limits(self.gen)
        self.labels = world.labels  # ground truth of the reset observation
        n = self.obs.q.shape[0]
        self.memory = torch.zeros_like(self.obs.voxels)
        self.state_cost = torch.zeros(n, 2, device=self.obs.voxels.device)
        self.seen = torch.zeros_like(self.obs.voxels, dtype=torch.bool)  # seen in this episode so far
        self.episodes_started = n
        self.device = self.obs.voxels.device
        self.history: CellHistory | None = None  # made on the first collect, for a model with motion
        self.near_memory: NearPointMemory | None = None  # likewise, for a model with the near-point memory

    def _drop(self, mem: torch.Tensor) -> torch.Tensor:
        if self.memory_dropout <= 0:
            return mem
        n = mem.shape[0]
        keep = torch.rand(n, generator=self.gen) >= self.memory_dropout
        return mem * keep.to(mem.device, mem.dtype).view(n, *([1] * (mem.dim() - 1)))

    @torch.no_grad()
    def collect(self, model: PerceptionModel, ticks: int, critic_inputs: bool = False) -> RolloutBatch:
        """Run ``ticks`` control ticks; the model (in eval mode for the rollout) provides the memory.
        ``critic_inputs``: also keep the critic head's inputs of every tick (one more forward, for the
        bootstrap tick T)."""
        was_training = model.training
        model.eval()
        T = int(ticks)
        obs0 = self.obs
        n = obs0.q.shape[0]
        g = tuple(obs0.voxels.shape[1:])
        dev = self.device
        vox = torch.empty((T + 1, n, *g), dtype=torch.int8, device=dev)
        mem = torch.empty((T + 1, n, *g), dtype=torch.float16, device=dev)
        pro = torch.empty((T + 1, n, obs0.proprio.shape[1]), dtype=torch.float32, device=dev)
        occ = torch.empty((T, n, *g), dtype=torch.bool, device=dev)
        vis = torch.empty((T, n, *g), dtype=torch.bool, device=dev)
        k = torch.empty((T, n, 2), dtype=torch.float32, device=dev)
        c = torch.empty((T, n, 2), dtype=torch.float32, device=dev)
        dn = torch.empty((T, n), dtype=torch.bool, device=dev)
        md = torch.empty((T, n), dtype=torch.float32, device=dev)
        osn = torch.empty((T, n, *g), dtype=torch.bool, device=dev)
        uses_tv = bool(getattr(model, "target_motion", False))
        tvel = torch.empty((T + 1, n, 3), dtype=torch.float32, device=dev) if uses_tv else None
        uses_near = bool(getattr(model, "near", False))
        require_near_points(
            model, obs0.near_points, "build it with WorldConfig(near_points=NearPointsConfig())"
        )
        if self.history is None:
            self.history = CellHistory.for_model(model, n, dev)
        if self.near_memory is None:
            self.near_memory = NearPointMemory.for_model(model, n, dev)
        nmem = self.near_memory
        rows = int(obs0.near_points.shape[1]) if nmem is None else nmem.count  # what the model reads
        near = torch.empty((T + 1, n, rows, 3), dtype=torch.float32, device=dev) if uses_near else None
        hist = self.history
        lag = (
            None
            if hist is None
            else torch.empty((T + 1, n, hist.ring.shape[-1]), dtype=torch.int8, device=dev)
        )
        c_in: list[torch.Tensor] = []
        hold = memory_holds(model)
        for t in range(T):
            o = self.obs
            m_in = self._drop(self.memory)
            vox[t], mem[t], pro[t] = o.voxels, m_in, o.proprio
            occ[t], vis[t] = self.labels.occupancy, self.labels.visible
            vis_t = self.labels.visible.bool()
            osn[t] = self.seen & ~vis_t
            self.seen |= vis_t
            k[t], md[t] = self.state_cost, o.mode.float()
            lag_t = None
            if hist is not None and lag is not None:
                lag_t = hist.lagged()
                lag[t] = lag_t.to(torch.int8)
            if tvel is not None:
                tvel[t] = o.target_velocity
            near_t = o.near_points if nmem is None else nmem.update(o.near_points, o.voxels >= 0, o.proprio)
            if near is not None:
                near[t] = near_t
            res = perceive(model, hist, o.voxels, m_in, o.proprio, lag_t, o.target_velocity, near_t)
            pred = res.occupancy()
            if critic_inputs:
                c_in.append(res.critic_input)
            out = self.world.step(self.world.nominal_action())
            cost = out.costs[:, :2].float()
            c[t], dn[t] = cost, out.dones
            d = out.dones[:, None]
            self.state_cost = torch.where(d, 0.0, cost)
            self.memory = torch.where(d.view(n, 1, 1, 1), 0.0, next_memory(hold, pred, o.voxels, self.memory))
            self.seen &= ~d.view(n, 1, 1, 1)
            if hist is not None:
                hist.reset(out.dones)
            if nmem is not None:
                nmem.reset(out.dones)
            self.obs, self.labels = out.obs, out.labels
            self.episodes_started += int(out.dones.sum())
        vox[T], mem[T], pro[T] = self.obs.voxels, self.memory, self.obs.proprio
        if tvel is not None:
            tvel[T] = self.obs.target_velocity
        if near is not None:  # the bootstrap tick's points (the next collect moves the memory on to them)
            o = self.obs
            near[T] = (
                o.near_points if nmem is None else nmem.merge(o.near_points, o.voxels >= 0, o.proprio)[0]
            )
        if hist is not None and lag is not None:
            lag[T] = hist.lagged().to(torch.int8)
        crit = None
        if critic_inputs:
            o = self.obs  # the bootstrap tick; its cells are not pushed (the next collect runs it again)
            lag_T = None if lag is None else lag[T].float()
            tv_T = o.target_velocity if uses_tv else None
            near_T = near[T] if near is not None else None
            c_in.append(model(o.voxels, self.memory, o.proprio, lag_T, tv_T, near_T).critic_input)
            crit = torch.stack(c_in)
        model.train(was_training)
        return RolloutBatch(vox, mem, pro, occ, vis, k, c, dn, md, osn, crit, lag, tvel, near)
