"""Analytic signed distances of the obstacle primitives, in torch (differentiable, batched).

Shapes follow :class:`toolaware_core.workcell.schema.SceneObstacle`: a ``box`` has edge lengths
``size``; a ``cylinder`` has ``size = (diameter, diameter, height)`` with its axis on the local z.
Distances are exact (the Euclidean signed distance: negative inside).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from toolaware_core.errors import ToolawareError


@dataclass(frozen=True)
class Primitive:
    """One obstacle primitive at a fixed pose."""

    shape: str
    """``box`` or ``cylinder``."""
    T_world_obstacle: np.ndarray
    """(4, 4) pose of the shape's centre in the world [m]."""
    size: tuple[float, float, float]
    """Box edge lengths, or (diameter, diameter, height) for a cylinder [m]."""
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Linear velocity of the centre, world frame [m/s] (used for prediction, not by the SDF)."""


def box_sdf(p: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Signed distance of points p (..., 3) in the box frame to a box of half extents (3,) [m]."""
    q = p.abs() - half
    outside = torch.linalg.vector_norm(q.clamp(min=0.0), dim=-1)
    inside = q.max(dim=-1).values.clamp(max=0.0)
    return outside + inside


def cylinder_sdf(p: torch.Tensor, radius: float, half_height: float) -> torch.Tensor:
    """Signed distance of points p (..., 3) in the cylinder frame (axis z) [m]."""
    r = torch.linalg.vector_norm(p[..., :2], dim=-1)
    d = torch.stack([r - radius, p[..., 2].abs() - half_height], dim=-1)
    outside = torch.linalg.vector_norm(d.clamp(min=0.0), dim=-1)
    inside = d.max(dim=-1).values.clamp(max=0.0)
    return outside + inside


def primitive_sdf(prim: Primitive, p_world: torch.Tensor) -> torch.Tensor:
    """Signed distance (...,) of world points p_world (..., 3) to one primitive [m]."""
    T = torch.as_tensor(prim.T_world_obstacle, dtype=p_world.dtype, device=p_world.device)
    p = (p_world - T[:3, 3]) @ T[:3, :3]  # R^T (p - t), row-vector form
    if prim.shape == "box":
        half = torch.as_tensor(prim.size, dtype=p_world.dtype, device=p_world.device) / 2
        return box_sdf(p, half)
    if prim.shape == "cylinder":
        return cylinder_sdf(p, float(prim.size[0]) / 2, float(prim.size[2]) / 2)
    raise ToolawareError(f"obstacle shape {prim.shape!r} is not supported; allowed: 'box', 'cylinder'")


def union_sdf(prims: list[Primitive], p_world: torch.Tensor, far: float = 10.0) -> torch.Tensor:
    """Minimum signed distance (...,) over primitives; ``far`` [m] where there are none."""
    if not prims:
        return torch.full(p_world.shape[:-1], far, dtype=p_world.dtype, device=p_world.device)
    d = torch.stack([primitive_sdf(pr, p_world) for pr in prims], dim=0)
    return d.min(dim=0).values


class PrimitiveSet:
    """Primitives with their poses and sizes as tensors on one device: a union SDF without host copies.

    ``union_sdf`` converts every pose per call (a host-to-device copy, hence a synchronization, on
    CUDA); a planner querying many batches per tick builds this once per perception update instead.
    Boxes and cylinders are each evaluated in one batched pass.

    Args:
        prims: the primitives.
        device, dtype: where the queries will be.
        far: distance where there are no primitives [m].
    """

    def __init__(
        self,
        prims: list[Primitive],
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
        far: float = 10.0,
    ) -> None:
        self.device, self.dtype, self.far = torch.device(device), dtype, far
        self.count = len(prims)
        for pr in prims:
            if pr.shape not in ("box", "cylinder"):
                raise ToolawareError(
                    f"obstacle shape {pr.shape!r} is not supported; allowed: 'box', 'cylinder'"
                )

        def pack(sel: list[Primitive]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
            if not sel:
                return None
            T = np.stack([np.asarray(p.T_world_obstacle, float) for p in sel])
            size = np.asarray([p.size for p in sel], float)
            as_t = lambda a: torch.as_tensor(a, dtype=dtype).to(self.device, non_blocking=True)  # noqa: E731
            return as_t(T[:, :3, :3]), as_t(T[:, :3, 3]), as_t(size / 2)

        self._boxes = pack([p for p in prims if p.shape == "box"])
        self._cyls = pack([p for p in prims if p.shape == "cylinder"])

    def __call__(self, p_world: torch.Tensor) -> torch.Tensor:
        """Minimum signed distance (...,) of world points (..., 3) over the primitives [m]."""
        lead = p_world.shape[:-1]
        if self.count == 0:
            return torch.full(lead, self.far, dtype=p_world.dtype, device=p_world.device)
        p = p_world.reshape(-1, 3)
        parts = []
        if self._boxes is not None:
            R, t, half = self._boxes
            local = (p[None] - t[:, None]) @ R  # R^T (p - t) per primitive, as primitive_sdf
            parts.append(box_sdf(local, half[:, None]).min(dim=0).values)
        if self._cyls is not None:
            R, t, half = self._cyls
            local = (p[None] - t[:, None]) @ R  # R^T (p - t) per primitive, as primitive_sdf
            r = torch.linalg.vector_norm(local[..., :2], dim=-1)
            d = torch.stack([r - half[:, None, 0], local[..., 2].abs() - half[:, None, 2]], dim=-1)
            outside = torch.linalg.vector_norm(d.clamp(min=0.0), dim=-1)
            parts.append((outside + d.max(dim=-1).values.clamp(max=0.0)).min(dim=0).values)
        d_min = parts[0] if len(parts) == 1 else torch.minimum(parts[0], parts[1])
        return d_min.reshape(lead)


class CachedUnion:
    """A :class:`PrimitiveSet` per (device, dtype), rebuilt when the primitives change."""

    def __init__(self, prims: list[Primitive] | None = None) -> None:
        self._prims: list[Primitive] = list(prims or [])
        self._sets: dict[tuple[torch.device, torch.dtype], PrimitiveSet] = {}

    def set(self, prims: list[Primitive]) -> None:
        """New primitives (drops the cached tensors)."""
        self._prims = list(prims)
        self._sets = {}

    def __call__(self, p_world: torch.Tensor) -> torch.Tensor:
        """Union signed distance (...,) [m]."""
        key = (p_world.device, p_world.dtype)
        s = self._sets.get(key)
        if s is None:
            s = self._sets[key] = PrimitiveSet(self._prims, p_world.device, p_world.dtype)
        return s(p_world)
