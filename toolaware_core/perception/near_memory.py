"""A memory of the near points: obstacle returns next to the arm that the arm itself now hides.

The near points (:mod:`~toolaware_core.perception.near_points`) are one camera frame's. An arm that
approaches an obstacle hides the obstacle's near side from the cameras: in Table I's ``dynamic_static``
(seed 0, session 25) the near points on the obstacle vanished about 30 ticks (0.6 s) before the contact, while
the clearance fell from 5.7 to 0.6 cm. :class:`NearPointMemory` keeps each env's near points of earlier
frames while

- the voxel the point lies in is not seen in the current frame (the observation grid reads ``UNSEEN``
  there: something in front hides it; a seen voxel would show the point again, or show it gone),
- the point lies more than ``robot_margin_m`` off the body and the tool box now (the arm has not moved
  into it: then it was the arm's own return or is no longer measurable),
- and it is younger than ``max_age_ticks`` (a moving obstacle leaves its old points behind);

and returns the current frame's near points together with those, the ``count`` nearest to the body or
the tool box. The perception model reads the result as its ``near_points`` input
(``PerceptionConfig.near_points_memory``); the caller keeps one memory per env set, as it keeps the
occupancy memory and the motion features' :class:`~toolaware_core.perception.motion.CellHistory`.
"""

from __future__ import annotations

from typing import Any

import torch


class NearPointMemory:
    """Near points of N envs over frames: ``update(near, seen, proprio) -> (N, count, 3)`` world frame
    (rows of inf: none).

    Args:
        n: envs.
        count: points kept and returned per env (the nearest to the body or the tool box).
        self_distance: the model's :class:`~toolaware_core.perception.self_geometry.SelfDistance` (the
            arm's distance to a point; the grid's cells for the voxel of a point).
        grid: (4, 4) world -> grid-index transform of the voxel grid (``voxel_index_transform``).
        grid_shape: (nx, ny, nz).
        max_age_ticks: a point older than this many updates is dropped.
        robot_margin_m: a remembered point this near the body or the tool box is dropped [m].
    """

    def __init__(
        self,
        n: int,
        count: int,
        self_distance: Any,
        grid: torch.Tensor,
        grid_shape: tuple[int, int, int],
        max_age_ticks: int,
        robot_margin_m: float = 0.02,
        device: str | torch.device = "cpu",
    ) -> None:
        self.count = int(count)
        self.sd = self_distance
        self.grid = grid.to(device=device, dtype=torch.float32)
        self.shape = tuple(int(s) for s in grid_shape)
        self.max_age = int(max_age_ticks)
        self.margin = float(robot_margin_m)
        self.points = torch.full((n, self.count, 3), float("inf"), device=device)
        self.age = torch.zeros((n, self.count), dtype=torch.long, device=device)

    @classmethod
    def for_model(cls, model: Any, n: int, device: str | torch.device = "cpu") -> NearPointMemory | None:
        """The memory a model with ``near_points_memory`` needs (None for other models)."""
        if not getattr(model, "near_memory", False):
            return None
        cfg = model.config
        sd = model.self_distance
        return cls(
            n,
            cfg.near_memory_count,
            sd,
            model.voxel_index_transform,
            tuple(model.grid_shape),
            cfg.near_memory_ticks,
            device=device,
        )

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Forget the points of the envs where ``mask`` (N,) is true (all when None); new tensors, not
        in-place writes (tensors an update made under ``torch.inference_mode`` may not be written outside)."""
        if mask is None:
            self.points = torch.full_like(self.points, float("inf"))
            self.age = torch.zeros_like(self.age)
            return
        m = mask.to(self.points.device).reshape(-1, 1)
        self.points = torch.where(m[..., None], float("inf"), self.points)
        self.age = torch.where(m, 0, self.age)

    def _voxel_of(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Flat voxel index (N, C) of world points p (N, C, 3) and whether it lies in the grid."""
        g = p @ self.grid[:3, :3].t() + self.grid[:3, 3]
        ijk = torch.floor(torch.nan_to_num(g, nan=-1.0, posinf=-1.0, neginf=-1.0)).long()
        shape = torch.tensor(self.shape, device=p.device)
        inside = ((ijk >= 0) & (ijk < shape)).all(-1)
        ijk = torch.minimum(ijk.clamp_min(0), shape - 1)
        flat = (ijk[..., 0] * self.shape[1] + ijk[..., 1]) * self.shape[2] + ijk[..., 2]
        return flat, inside

    @torch.no_grad()
    def update(self, near: torch.Tensor, seen: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """This frame's near points ``near`` (N, K, 3), the voxels it saw ``seen`` (N, M) bool (the
        observation grid >= 0) and the arm ``proprio`` (N, P) -> the points the model reads (N, count, 3);
        the memory moves on to them."""
        self.points, self.age = self.merge(near, seen, proprio)
        return self.points

    @torch.no_grad()
    def merge(
        self, near: torch.Tensor, seen: torch.Tensor, proprio: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """What :meth:`update` returns and keeps (points (N, count, 3), ages (N, count)), leaving the
        memory as it is."""
        old = self.points
        flat, inside = self._voxel_of(old)
        unseen = ~torch.gather(seen.reshape(seen.shape[0], -1), 1, flat)
        ok = torch.isfinite(old).all(-1) & inside & unseen & (self.age + 1 < self.max_age)
        cand = torch.cat([near.to(old.dtype), torch.where(ok[..., None], old, float("inf"))], dim=1)
        age = torch.cat([torch.zeros_like(near[..., 0], dtype=torch.long), self.age + 1], dim=1)
        d_body, d_tool = self.sd.point_parts(proprio, cand)
        d = torch.minimum(d_body, d_tool)
        fresh = torch.zeros_like(d, dtype=torch.bool)
        fresh[:, : near.shape[1]] = True
        keep = torch.isfinite(cand).all(-1) & (fresh | (d > self.margin))
        d = torch.where(keep, d, float("inf"))
        k = min(self.count, d.shape[1])
        idx = torch.topk(d, k, dim=1, largest=False).indices  # the nearest first
        pts = torch.gather(cand, 1, idx[..., None].expand(-1, -1, 3))
        pts = torch.where(torch.isfinite(torch.gather(d, 1, idx))[..., None], pts, float("inf"))
        out = torch.full_like(self.points, float("inf"))
        out[:, :k] = pts
        a = torch.zeros_like(self.age)
        a[:, :k] = torch.gather(age, 1, idx)
        return out, a


__all__ = ["NearPointMemory"]
