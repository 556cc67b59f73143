"""The workspace grid of the training world: voxel scatter of point returns, and the ESDF label grid.

Voxel (i, j, k) has its centre at ``T_world_workspace @ (-size/2 + (idx + 0.5) * res)``
(docs/interfaces.md); flat index ``(i * ny + j) * nz + k``.
"""

from __future__ import annotations

import numpy as np
import torch

from toolaware_core.geometry.sdf_torch import BIG, prism_sdf
from toolaware_core.workcell.schema import Workcell
from toolaware_core.world.camera import workspace_transform


def voxel_centres(wc: Workcell) -> np.ndarray:
    """(nx, ny, nz, 3) voxel centres, world frame [m]."""
    ws = wc.workspace
    axes = [(-s / 2 + (np.arange(n) + 0.5) * ws.resolution) for s, n in zip(ws.size, ws.grid_shape)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    T = workspace_transform(wc)
    return g @ T[:3, :3].T + T[:3, 3]


def scatter_occupancy(flat: torch.Tensor, ok: torch.Tensor, n_voxels: int) -> torch.Tensor:
    """Occupancy (N, V) float32 in {0, 1}: 1 where at least one return ``ok`` (N, R) falls in the voxel."""
    N = flat.shape[0]
    occ = torch.zeros(N, n_voxels + 1, dtype=torch.float32, device=flat.device)
    idx = torch.where(ok, flat, torch.full_like(flat, n_voxels))
    occ.scatter_(1, idx, 1.0)
    return occ[:, :n_voxels]


class EsdfGrid:
    """Ground-truth signed distance of every voxel centre to the obstacles and fixtures.

    For an upright workspace (roll = pitch = 0) the prisms' SDF separates into a footprint part over
    the (nx, ny) columns and a height part over the nz levels, combined exactly per voxel
    (``sqrt(max(d2,0)^2 + max(dz,0)^2) + min(max(d2, dz), 0)``); otherwise every centre is evaluated.
    The fixtures' part is static and computed once.

    Args:
        wc: the workcell; fixtures: (F, PRISM_DIM) fixture prisms; device.
    """

    def __init__(self, wc: Workcell, fixtures: torch.Tensor, device: torch.device) -> None:
        c = voxel_centres(wc)
        self.shape = wc.grid_shape
        self.device = device
        self.centres = torch.as_tensor(c.reshape(-1, 3), dtype=torch.float32, device=device)
        roll, pitch, _ = wc.workspace.pose.rpy
        self.separable = abs(roll) < 1e-9 and abs(pitch) < 1e-9
        nx, ny, nz = self.shape
        self.col_xy = torch.as_tensor(c[:, :, 0, :2].reshape(-1, 2), dtype=torch.float32, device=device)
        self.level_z = torch.as_tensor(c[0, 0, :, 2], dtype=torch.float32, device=device)
        if fixtures.shape[0]:
            self.static = prism_sdf(self.centres[:, None, :], fixtures[None]).min(-1).values
        else:
            self.static = torch.full((nx * ny * nz,), BIG, device=device)

    def __call__(self, prism: torch.Tensor, on: torch.Tensor) -> torch.Tensor:
        """ESDF (N, V) [m] of obstacles ``prism`` (N, K, PRISM_DIM) (``on`` (N, K) bool) and fixtures."""
        N, K = on.shape
        if K == 0:
            return self.static[None].expand(N, -1).clone()
        if not self.separable:
            d = prism_sdf(self.centres[None, :, None, :], prism[:, None])  # (N, V, K)
            d = torch.where(on[:, None], d, torch.full_like(d, BIG)).min(-1).values
            return torch.minimum(d, self.static[None])
        # only the obstacles that exist: (M,) of them, M = on.sum()
        n_idx, k_idx = torch.nonzero(on, as_tuple=True)
        out = self.static[None].expand(N, -1).clone()
        if n_idx.numel() == 0:
            return out
        pr = prism[n_idx, k_idx][:, None, :]  # (M, 1, PRISM_DIM)
        # footprint distances (M, C) and height distances (M, nz), combined exactly per voxel
        dx = self.col_xy[None, :, 0] - pr[..., 0]
        dy = self.col_xy[None, :, 1] - pr[..., 1]
        c, s = pr[..., 2], pr[..., 3]
        lx = (c * dx + s * dy).abs() - pr[..., 4]
        ly = (-s * dx + c * dy).abs() - pr[..., 5]
        d2 = torch.sqrt(lx.clamp(min=0) ** 2 + ly.clamp(min=0) ** 2) + torch.maximum(lx, ly).clamp(max=0)
        d2 = d2 - pr[..., 6]
        dz = (self.level_z[None, :] - pr[..., 7]).abs() - pr[..., 8]
        a, b = d2[:, :, None], dz[:, None, :]  # (M, C, 1), (M, 1, nz)
        d = torch.sqrt(a.clamp(min=0) ** 2 + b.clamp(min=0) ** 2) + torch.maximum(a, b).clamp(max=0)
        row = n_idx[:, None].expand(-1, out.shape[1])
        return out.scatter_reduce_(0, row, d.reshape(n_idx.numel(), -1), reduce="amin")
