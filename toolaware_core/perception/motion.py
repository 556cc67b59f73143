"""Obstacle-motion features of the safety critic, and the history of cells they need.

The critic's label is "a violation within the next 0.5 s under the nominal controller". Session 15
measured that it is about *relative* motion: ranking it by the ground-truth clearance now gives an AUROC
of 0.850 (body), moving only the arm or only the obstacles ranks it worse, moving both 0.939
(docs/perception.md, "Session 15"). The model's one-frame memory hardly carries the obstacles' velocity,
so ``PerceptionConfig.critic_motion`` gives the critic a few distances that do, all from the current
body and tool box (the self distance the model computes anyway):

* to the nearest predicted-occupied cell (probability > 0.5, off the fixtures) beyond the measured shell
  (``measured_inner_m``, where no robot point can fall) now;
* to the same cells of ``motion_lag_ticks`` ago, which the caller keeps (:class:`CellHistory`): an
  obstacle coming closer shows as "older cells farther than the current ones";

each clipped at ``motion_clip_m`` and divided by it, body and tool box, and the arm's joint displacement
over the lag at its last step's rate [rad] (the proprio's joint history). Nothing here is learned; the
critic's MLP learns what to make of them. The arm extrapolated along its joint step (a second forward
kinematics at batch 1) was tried and left out: it cost 0.38 ms more per tick (docs/perception.md, session 16).
"""

from __future__ import annotations

import math
from typing import Any

import torch

NO_FRAME = -1.0
"""Value of a :meth:`CellHistory.lagged` row that has no frame that old (episode start): the lagged
features then copy the current ones (no motion seen)."""

MOTION_FEATURES = 5
"""Length of :func:`motion_features`' vector."""


def motion_cells(occ_logits: torch.Tensor, fixture_free: torch.Tensor) -> torch.Tensor:
    """(N, M) bool: the cells predicted occupied (logit > 0) off the fixtures (``fixture_free`` (M,) or
    any shape of M cells, 1 = counts); what :class:`CellHistory` keeps."""
    n = occ_logits.shape[0]
    return (occ_logits.detach().reshape(n, -1) > 0) & (fixture_free.reshape(1, -1) > 0)


def motion_features(
    cells_now: torch.Tensor,
    lagged: torch.Tensor | None,
    proprio: torch.Tensor,
    d_body: torch.Tensor,
    d_tool: torch.Tensor,
    *,
    nq: int,
    inner_m: float,
    clip_m: float,
    lag_ticks: int,
) -> torch.Tensor:
    """(N, :data:`MOTION_FEATURES`) critic features (module docstring): the nearest-cell distances of
    body and tool box, now and to the lagged cells, each clipped at ``clip_m`` and divided by it, as
    [body now, body lagged, tool now, tool lagged], then the joint displacement over ``lag_ticks`` at the
    last step's rate [rad].

    Args:
        cells_now: (N, M) bool, :func:`motion_cells` of this tick.
        lagged: (N, M) float, :meth:`CellHistory.lagged` (rows of :data:`NO_FRAME`: none); None: none.
        proprio: (N, P); its first 2 nq entries are the current and the previous joint positions.
        d_body, d_tool: (N, M) cell distances to the body capsules and to the tool box now [m].
    """
    beyond = torch.minimum(d_body, d_tool) > inner_m
    now = cells_now & beyond
    lag = now if lagged is None else torch.where(lagged[:, :1] < 0, now, (lagged > 0.5) & beyond)
    dist = torch.stack([d_body, d_tool], dim=1)[:, :, None]  # (N, 2, 1, M)
    cells = torch.stack([now, lag], dim=1)[:, None]  # (N, 1, 2, M)
    near = torch.where(cells, dist, torch.full_like(dist, clip_m)).amin(-1).clamp(max=clip_m) / clip_m
    speed = (proprio[:, :nq] - proprio[:, nq : 2 * nq]).norm(dim=-1, keepdim=True) * lag_ticks
    return torch.cat([near.reshape(-1, 4), speed], dim=-1)


class CellHistory:
    """The :func:`motion_cells` of the last ``lag`` ticks per env, for the motion features.

    Per tick: ``lagged()`` before the model, ``push(model.motion_cells(out.occ_logits))`` after it,
    ``reset(dones)`` where an episode ended (its next frame is a new episode's first).

    Args:
        num_envs: N.
        num_cells: M, the grid's cell count.
        lag: ticks (``PerceptionConfig.motion_lag_ticks``).
        device: where the ring lives.
    """

    def __init__(self, num_envs: int, num_cells: int, lag: int, device: str | torch.device = "cpu") -> None:
        if int(lag) < 1:
            raise ValueError(f"CellHistory lag: got {lag}; allowed: an integer >= 1")
        self.lag = int(lag)
        self.ring = torch.zeros(self.lag, int(num_envs), int(num_cells), dtype=torch.bool, device=device)
        self.age = torch.zeros(int(num_envs), dtype=torch.long, device=device)
        self.ptr = 0

    @classmethod
    def for_model(
        cls, model: object, num_envs: int, device: str | torch.device = "cpu"
    ) -> CellHistory | None:
        """The history a model with motion features needs (None for a model without them)."""
        if not getattr(model, "motion", False):
            return None
        cfg = model.config  # type: ignore[attr-defined]
        n_cells = math.prod(model.grid_shape)  # type: ignore[attr-defined]
        return cls(num_envs, n_cells, cfg.motion_lag_ticks, device)

    def lagged(self) -> torch.Tensor:
        """(N, M) float: the cells of ``lag`` ticks ago (1 / 0), rows of :data:`NO_FRAME` where the episode
        is younger."""
        old = self.ring[self.ptr].float()
        return torch.where((self.age >= self.lag)[:, None], old, torch.full_like(old, NO_FRAME))

    def push(self, cells: torch.Tensor) -> None:
        """Keep this tick's cells (N, M) bool."""
        self.ring[self.ptr] = cells
        self.ptr = (self.ptr + 1) % self.lag
        self.age = self.age + 1

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Forget the envs where mask (N,) is true (all when None): their next ``lag`` ticks have no lagged
        frame."""
        if mask is None:
            self.age = torch.zeros_like(
                self.age
            )  # not in place: ``age`` may come from an inference-mode push
        else:
            self.age = torch.where(mask.to(self.age.device), torch.zeros_like(self.age), self.age)


def perceive(
    model: Any,
    history: CellHistory | None,
    voxels: torch.Tensor,
    prev_occ: torch.Tensor,
    proprio: torch.Tensor,
    lagged: torch.Tensor | None = None,
    target_velocity: torch.Tensor | None = None,
    near_points: torch.Tensor | None = None,
) -> Any:
    """One tick of ``model`` (a ``PerceptionModel``, a ``FrozenPerception`` or any callable of
    (voxels, prev_occ, proprio)) with its cell history: without one (None) the plain call; with one the
    model also gets the lagged cells (``lagged`` when given, else ``history.lagged()``), and this tick's
    cells are pushed. A model whose path look-ahead moves the target (``target_motion``) also gets
    ``target_velocity`` (N, 3) [m/s] (None: a fixed target), one that reads the near points (``near``)
    ``near_points`` (N, K, 3) world frame (None: none); other models never see them. The caller still
    resets the history where episodes end."""
    extra: dict[str, torch.Tensor | None] = {}
    if getattr(model, "target_motion", False):
        extra["target_velocity"] = target_velocity
    if getattr(model, "near", False):
        extra["near_points"] = near_points
    lag = None
    if history is not None:
        lag = history.lagged() if lagged is None else lagged
    if lag is None and not extra:
        return model(voxels, prev_occ, proprio)
    out = model(voxels, prev_occ, proprio, lag, **extra)
    if history is not None:
        history.push(model.motion_cells(out.occ_logits))
    return out


__all__ = ["MOTION_FEATURES", "NO_FRAME", "CellHistory", "motion_cells", "motion_features", "perceive"]
