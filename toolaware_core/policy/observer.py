"""The frozen perception model with its occupancy memory, as the policy sees it in a batched world.

Each control tick the model gets the current voxels, its own previous occupancy prediction (the memory
that keeps occluded space; ``memory.next_memory`` updates it) and the proprio vector; the memory of an
env is cleared when its episode ends. The model is frozen (eval mode, no gradients) during policy
training, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.perception.clearance import ClosingSpeed, clearance_inputs
from toolaware_core.perception.memory import memory_holds, next_memory
from toolaware_core.perception.motion import CellHistory, perceive
from toolaware_core.perception.near_memory import NearPointMemory
from toolaware_core.perception.near_points import require_near_points


class PerceptionLike(Protocol):
    """What :class:`PerceptionMemory` needs of a perception model (``toolaware_core.perception.PerceptionModel``)."""

    latent_dim: int

    def __call__(
        self,
        voxels: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        lagged_cells: torch.Tensor | None = None,
    ) -> Any:
        """Returns an object with ``latent (N, L)``, ``occ_logits (N, nx, ny, nz)``, ``v_body``, ``v_tool`` (N,)."""
        ...


@dataclass
class Perceived:
    """What the frozen perception says about the current observation."""

    latent: torch.Tensor
    """(N, L) latent vector."""
    v_body: torch.Tensor
    """(N,) body safety critic in [0, 1]."""
    v_tool: torch.Tensor
    """(N,) tool safety critic in [0, 1]."""
    occupancy: torch.Tensor
    """(N, nx, ny, nz) predicted obstacle probabilities (the next tick's memory)."""
    clearance: torch.Tensor | None = None
    """(N, 3 (C + 1)) perceived clearances (:func:`~toolaware_core.perception.clearance.perceived_clearances`)
    when asked for."""
    closing: torch.Tensor | None = None
    """(N, C + 1) closing-speed estimate (:class:`~toolaware_core.perception.clearance.ClosingSpeed`) [m/s]
    while :meth:`PerceptionMemory.track_closing` is on."""


class PerceptionMemory:
    """Runs a frozen perception model tick by tick and keeps each env's occupancy memory.

    Args:
        model: the perception model (moved to eval mode; its parameters are not trained here).
        num_envs: N.
        grid_shape: (nx, ny, nz).
        device: where the memory lives.
        initial_occupancy: value of the memory at an episode start (probability).
    """

    def __init__(
        self,
        model: PerceptionLike,
        num_envs: int,
        grid_shape: tuple[int, int, int],
        device: torch.device | str,
        initial_occupancy: float = 0.0,
    ) -> None:
        self.model = model
        if isinstance(model, torch.nn.Module):
            model.eval()
            for p in model.parameters():
                p.requires_grad_(False)
        self.initial_occupancy = float(initial_occupancy)
        self.memory = torch.full((num_envs, *grid_shape), self.initial_occupancy, device=device)
        self.history = CellHistory.for_model(model, num_envs, device)
        """The older cells of the critic's motion features (None for a model without them)."""
        self.near_memory = NearPointMemory.for_model(model, num_envs, device)
        """The near-point memory of a model with ``near_points_memory`` (None for others)."""
        self._hold = memory_holds(model)  # the memory keeps hidden cells' last seen prediction
        self._closing_args: tuple[float, float, float] | None = None
        self.closing: ClosingSpeed | None = None
        """The closing-speed estimate (allocated on the first :meth:`observe` after :meth:`track_closing`)."""

    def track_closing(self, res_m: float, dt: float, tau_s: float = 0.5) -> None:
        """From now on also estimate each env's closing speeds (``Perceived.closing``, from
        :func:`~toolaware_core.perception.clearance.shelled_clearances` every tick): grid resolution
        ``res_m`` [m], control period ``dt`` and averaging time ``tau_s`` [s]."""
        self._closing_args = (float(res_m), float(dt), float(tau_s))
        self.closing = None

    @property
    def latent_dim(self) -> int:
        """Latent size L of the model."""
        return int(self.model.latent_dim)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Clear the memory of the envs where mask (N,) is true (all when None)."""
        if mask is None:
            self.memory.fill_(self.initial_occupancy)
        else:  # no host sync: a select instead of boolean indexing
            keep = ~mask.reshape(-1, *([1] * (self.memory.dim() - 1)))
            self.memory = torch.where(keep, self.memory, torch.full_like(self.memory, self.initial_occupancy))
        if self.closing is not None:
            self.closing.reset(mask)
        if self.history is not None:
            self.history.reset(mask)
        if self.near_memory is not None:
            self.near_memory.reset(mask)

    def observe_world(self, obs: Any, clearance: bool = False) -> Perceived:
        """:meth:`observe` of a batched world's observation (``WorldObs``: its voxels, proprio, target
        velocity and near points; a stand-in without the last two gives none)."""
        return self.observe(
            obs.voxels,
            obs.proprio,
            clearance=clearance,
            target_velocity=getattr(obs, "target_velocity", None),
            near_points=getattr(obs, "near_points", None),
        )

    @torch.no_grad()
    def observe(
        self,
        voxels: torch.Tensor,
        proprio: torch.Tensor,
        clearance: bool = False,
        target_velocity: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> Perceived:
        """One tick: run the model on (voxels (N, nx, ny, nz), memory, proprio (N, P)) and update the memory;
        ``clearance``: also the perceived clearances (the model needs its ``self_distance``);
        ``target_velocity`` (N, 3) [m/s]: for a model whose path look-ahead moves the target;
        ``near_points`` (N, K, 3) world frame: for a model that reads them."""
        require_near_points(
            self.model,
            near_points,
            "run the policy's world with near points (eval policy --near-points; "
            "WorldConfig(near_points=NearPointsConfig()))",
        )
        prev = self.memory
        if self.near_memory is not None and near_points is not None:
            near_points = self.near_memory.update(near_points, voxels >= 0, proprio)
        out = perceive(
            self.model,
            self.history,
            voxels,
            prev,
            proprio,
            target_velocity=target_velocity,
            near_points=near_points,
        )
        occ = torch.sigmoid(out.occ_logits)
        self.memory = next_memory(self._hold, occ, voxels, prev)
        clr = closing = None
        if clearance or self._closing_args is not None:
            sd = getattr(self.model, "self_distance", None)
            if sd is None:
                raise ToolawareError(
                    "perceived clearances need a perception model with a self-distance channel"
                )
            clr, shelled = clearance_inputs(
                sd, voxels, prev, occ, proprio, clearance=clearance, shelled=self._closing_args is not None
            )
            if shelled is not None and self._closing_args is not None:
                pred, mem = shelled
                if self.closing is None:
                    res_m, dt, tau_s = self._closing_args
                    self.closing = ClosingSpeed(
                        pred.shape[0], pred.shape[1], res_m, dt, tau_s, device=pred.device
                    )
                closing = self.closing.update(pred, mem)
        return Perceived(out.latent, out.v_body, out.v_tool, occ, clr, closing)
