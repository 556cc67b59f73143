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
