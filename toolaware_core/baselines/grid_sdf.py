"""A signed-distance field sampled on a regular grid and read back by trilinear interpolation.

Perceptions whose distance is costly per point (a set of convex hulls, a neural network) evaluate
it once per tick on this grid; APF and MPPI then query millions of points per tick cheaply.
Interpolation (``torch.nn.functional.grid_sample``) is differentiable in the query points, so the
APF's autograd gradient flows through it. Points outside the grid read the nearest border value plus their distance to the grid box.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from toolaware_core.workcell.schema import Workcell


@dataclass(frozen=True)
class GridSpec:
    """An axis-aligned grid in the world frame."""

    lower: tuple[float, float, float]
    """Corner of the first sample, world frame [m]."""
    resolution: float
    """Sample spacing [m]."""
    shape: tuple[int, int, int]
    """Samples along x, y, z."""

    @staticmethod
    def around_workspace(wc: Workcell, margin: float = 0.25, resolution: float = 0.025) -> GridSpec:
        """The workspace's bounding box (world axes) grown by ``margin`` [m] on every side."""
        ws = wc.workspace
        from toolaware_core.geometry.transforms import make_transform

        T = make_transform(ws.pose.xyz, ws.pose.rpy)
        half = np.asarray(ws.size) / 2
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        world = corners @ T[:3, :3].T + T[:3, 3]
        lo, hi = world.min(axis=0) - margin, world.max(axis=0) + margin
        shape = tuple(int(np.ceil((h - lw) / resolution)) + 1 for lw, h in zip(lo, hi))
        return GridSpec(tuple(float(v) for v in lo), resolution, shape)  # type: ignore[arg-type]

    def points(self) -> np.ndarray:
        """(nx, ny, nz, 3) sample positions, world frame [m]."""
        axes = [lw + np.arange(n) * self.resolution for lw, n in zip(self.lower, self.shape)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


class GridSDF:
    """Distance values (nx, ny, nz) [m] on a :class:`GridSpec`, with trilinear lookup."""

    def __init__(self, spec: GridSpec, values: torch.Tensor) -> None:
        if tuple(values.shape) != spec.shape:
            raise ValueError(f"values shape {tuple(values.shape)} != grid shape {spec.shape}")
        self.spec = spec
        self.values = values
        lo = torch.as_tensor(spec.lower, dtype=values.dtype, device=values.device)
        ext = torch.as_tensor(
            [(n - 1) * spec.resolution for n in spec.shape], dtype=values.dtype, device=values.device
        )
        self._lo, self._ext = lo, ext
        # grid_sample wants (N, C, D, H, W) with W indexed by x: store as (1, 1, nz, ny, nx)
        self._vol = values.permute(2, 1, 0)[None, None].contiguous()
        self._copies: dict[tuple[torch.device, torch.dtype], tuple[torch.Tensor, ...]] = {}

    def _on(self, like: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(volume, lower corner, extent) on the device and dtype of ``like``, copied once."""
        key = (like.device, like.dtype)
        c = self._copies.get(key)
        if c is None:
            c = self._copies[key] = tuple(t.to(dtype=like.dtype).to(like.device, non_blocking=True)
                                          for t in (self._vol, self._lo, self._ext))  # fmt: skip
        return c

    @staticmethod
    def from_function(
        spec: GridSpec, fn: Callable[[torch.Tensor], torch.Tensor], device: str = "cpu"
    ) -> GridSDF:
        """Sample ``fn(points (M, 3)) -> (M,)`` on the grid."""
        pts = torch.as_tensor(spec.points().reshape(-1, 3), dtype=torch.float32, device=device)
        with torch.no_grad():
            vals = fn(pts).reshape(spec.shape).to(torch.float32)
        return GridSDF(spec, vals)

    def __call__(self, p_world: torch.Tensor) -> torch.Tensor:
        """Trilinearly interpolated distance (...,) at world points (..., 3)."""
        lead = p_world.shape[:-1]
        vol, lo, ext = self._on(p_world)
        g = (p_world.reshape(1, -1, 1, 1, 3) - lo) / ext * 2 - 1  # normalized (x, y, z) in [-1, 1]
        out = F.grid_sample(vol, g, mode="bilinear", padding_mode="border", align_corners=True).reshape(lead)
        # outside the grid: the border value plus the distance to the grid box (distances grow away)
        p = p_world.reshape(*lead, 3)
        outside = torch.linalg.vector_norm(
            torch.clamp(torch.maximum(lo - p, p - (lo + ext)), min=0.0), dim=-1
        )
        return out + outside
