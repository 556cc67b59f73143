"""Simulated depth cameras: culled, batched ray casting against the scene's primitives, D435-like noise.

Rays (static per camera, built once):
    An angular grid of rays covers only the screen footprint of the workspace box; its spacing is
    ``res / (d_max * sqrt(rays_per_face))`` so a voxel face seen head-on at the farthest voxel centre
    ``d_max`` gets about ``rays_per_face`` rays (never denser than the camera's pixels). Rays that miss
    the workspace box are dropped. Rays are grouped in ``tile x tile`` blocks.
Static scene:
    The fixtures (table) never move: each ray's fixture hit ``t_static`` is computed once.
Per frame (dynamic primitives: obstacles, robot capsules, tool parts):
    Each primitive's conservative screen rectangle (projected corners of a bounding box) selects the
    ray tiles it may hit; only those (env, primitive, tile) pairs are intersected, and the nearest
    hit per ray is kept with ``scatter_reduce(amin)``. The work is proportional to the screen area the
    primitives cover, not to rays x primitives.
Noise (per valid ray):
    depth ``z = t * d_z``; ``z += N(0, (noise_base + k z^2)^2)``; with probability ``dropout`` no
    return; with probability ``speckle`` a uniform random depth within ``range_m``; returns outside
    ``range_m`` are dropped. One uniform draw decides dropout and speckle and gives the speckle depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from toolaware_core.geometry.raycast_torch import (
    fan_capsule,
    fan_obb,
    fan_prism_box,
    fan_prism_cylinder,
    first_hit,
)
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.workcell.schema import CameraConfig, Workcell
from toolaware_core.world.config import CameraSimConfig


@dataclass
class DynamicPrimitives:
    """The moving geometry of N environments, world frame [m].

    Attributes:
        cap_p0, cap_p1: (N, C, 3) capsule segments; cap_r: (N, C) radii; cap_on: (N, C) bool.
        box_c: (N, B, 3) oriented box centres; box_R: (N, B, 3, 3) their axes (columns, world);
            box_h: (N, B, 3) half extents; box_on: (N, B) bool.
        prism: (N, M, PRISM_DIM) upright prisms; prism_cyl: (N, M) bool; prism_on: (N, M) bool.
    """

    cap_p0: torch.Tensor
    cap_p1: torch.Tensor
    cap_r: torch.Tensor
    cap_on: torch.Tensor
    box_c: torch.Tensor
    box_R: torch.Tensor
    box_h: torch.Tensor
    box_on: torch.Tensor
    prism: torch.Tensor
    prism_cyl: torch.Tensor
    prism_on: torch.Tensor


_CUBE = torch.tensor(
    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=torch.float32
)


def workspace_transform(wc: Workcell) -> np.ndarray:
    """T_world_workspace (4, 4)."""
    return make_transform(wc.workspace.pose.xyz, wc.workspace.pose.rpy)


class DepthCamera:
    """One simulated depth camera of a workcell (see the module docstring).

    Args:
        wc: the workcell (workspace grid and fixtures).
        cam: the camera.
        fixtures: (F, PRISM_DIM) fixture prisms and (F,) cylinder flags, or None.
        cfg: ray sampling settings.
        device: where to compute.
    """

    def __init__(
        self,
        wc: Workcell,
        cam: CameraConfig,
        fixtures: tuple[torch.Tensor, torch.Tensor] | None,
        cfg: CameraSimConfig,
        device: torch.device,
    ) -> None:
        self.cam, self.cfg, self.device = cam, cfg, device
        f32 = torch.float32
        T_wc = make_transform(cam.pose.xyz, cam.pose.rpy)
        T_ws = workspace_transform(wc)
        ws = wc.workspace
        size = np.asarray(ws.size, float)
        self.res = ws.resolution
        self.grid_shape = ws.grid_shape
        fx, fy, cx, cy = cam.focal_lengths()
        self.fx, self.fy, self.cx, self.cy = fx, fy, cx, cy
        W, H = cam.resolution
        R_wc, o = T_wc[:3, :3], T_wc[:3, 3]
        # voxel centres and workspace corners in the camera frame
        axes = [(-s / 2 + (np.arange(n) + 0.5) * self.res) for s, n in zip(size, self.grid_shape)]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        centres = g @ T_ws[:3, :3].T + T_ws[:3, 3]
        corners = (np.array(_CUBE.tolist()) * size / 2) @ T_ws[:3, :3].T + T_ws[:3, 3]
        cc = (corners - o) @ R_wc
        if np.all(cc[:, 2] > 1e-3):
            u = fx * cc[:, 0] / cc[:, 2] + cx
            v = fy * cc[:, 1] / cc[:, 2] + cy
            u_lo, u_hi = max(u.min(), 0.0), min(u.max(), W - 1.0)
            v_lo, v_hi = max(v.min(), 0.0), min(v.max(), H - 1.0)
        else:
            u_lo, u_hi, v_lo, v_hi = 0.0, W - 1.0, 0.0, H - 1.0
        d_max = float(np.linalg.norm(centres - o, axis=1).max())
        spacing = self.res / (d_max * math.sqrt(cfg.rays_per_face))
        self.stride = max(spacing * min(fx, fy), 1.0)
        """Ray spacing in full-resolution pixels."""
        t = cfg.tile
        wr = max(int(math.floor((u_hi - u_lo) / self.stride)) + 1, 1)
        hr = max(int(math.floor((v_hi - v_lo) / self.stride)) + 1, 1)
        self.tu, self.tv = -(-wr // t), -(-hr // t)
        self.u0, self.v0 = u_lo, v_lo
        gu = u_lo + self.stride * np.arange(self.tu * t)
        gv = v_lo + self.stride * np.arange(self.tv * t)
        uu, vv = np.meshgrid(gu, gv, indexing="xy")  # (hr_pad, wr_pad)
        in_img = (uu <= u_hi + 1e-9) & (vv <= v_hi + 1e-9)
        d_cam = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu)], -1)
        d_cam /= np.linalg.norm(d_cam, axis=-1, keepdims=True)
        d_world = d_cam @ R_wc.T
        # keep rays that cross the workspace box
        o_ws = (o - T_ws[:3, 3]) @ T_ws[:3, :3]
        d_ws = d_world @ T_ws[:3, :3]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(np.abs(d_ws) < 1e-12, 1e-12, d_ws)
            t1, t2 = (-size / 2 - o_ws) * inv, (size / 2 - o_ws) * inv
        t_in = np.minimum(t1, t2).max(-1)
        t_out = np.maximum(t1, t2).min(-1)
        zmin, zmax = cam.range_m
        valid = (
            in_img
            & (t_in <= t_out)
            & (t_out > 0)
            & (t_out * d_cam[..., 2] >= zmin)
            & (np.maximum(t_in, 0) * d_cam[..., 2] <= zmax)
        )

        def tiles(a: np.ndarray) -> np.ndarray:
            a = a.reshape(self.tv, t, self.tu, t, *a.shape[2:])
            return np.moveaxis(a, 2, 1).reshape(self.tv * self.tu, t * t, *a.shape[4:])

        tvalid = tiles(valid)
        keep = tvalid.any(axis=1)
        self.tile_map = torch.full((self.tv * self.tu,), -1, dtype=torch.long)
        self.tile_map[torch.from_numpy(np.nonzero(keep)[0])] = torch.arange(int(keep.sum()))
        self.tile_map = self.tile_map.to(device)
        self.n_tiles = int(keep.sum())
        self.dirs = torch.as_tensor(tiles(d_world)[keep], dtype=f32, device=device)  # (T, S, 3)
        self.valid = torch.as_tensor(tvalid[keep], device=device)  # (T, S)
        self.dz = torch.as_tensor(tiles(d_cam[..., 2])[keep], dtype=f32, device=device)
        self.origin = torch.as_tensor(o, dtype=f32, device=device)
        self.R_wc = torch.as_tensor(R_wc, dtype=f32, device=device)
        flat_valid = self.valid.reshape(-1)
        self.ray_index = torch.nonzero(flat_valid).squeeze(-1)
        """(R,) flat (tile * S + slot) indices of the valid rays."""
        self.n_rays = int(self.ray_index.numel())
        self.t_static = torch.full_like(self.dz, float("inf"))
        if fixtures is not None and fixtures[0].shape[0] > 0:
            self.t_static = first_hit(self.origin, self.dirs.reshape(-1, 3), prism=fixtures).reshape(
                self.dz.shape
            )
        self.s_static = torch.nan_to_num(1.0 / self.t_static, posinf=0.0)
        """(T, S) inverse fixture-hit distance [1/m] (0: no fixture on the ray)."""
        self.planes = self.dirs.permute(2, 0, 1).contiguous()  # (3, T, S)
        # visibility: each voxel centre's nearest ray, and its distance from the camera
        vc = (centres - o) @ R_wc
        with np.errstate(divide="ignore", invalid="ignore"):
            vu = fx * vc[:, 0] / vc[:, 2] + cx
            vv_ = fy * vc[:, 1] / vc[:, 2] + cy
        iu = np.rint((vu - u_lo) / self.stride)
        iv = np.rint((vv_ - v_lo) / self.stride)
        ok = (vc[:, 2] >= zmin) & (vc[:, 2] <= zmax) & (iu >= 0) & (iv >= 0)
        ok &= (iu < self.tu * t) & (iv < self.tv * t) & np.isfinite(iu) & np.isfinite(iv)
        iu = np.where(ok, iu, 0).astype(np.int64)
        iv = np.where(ok, iv, 0).astype(np.int64)
        tile_grid = (iv // t) * self.tu + (iu // t)
        slot = (iv % t) * t + (iu % t)
        tm = self.tile_map.cpu().numpy()[tile_grid]
        ok &= tm >= 0
        flat = np.where(ok, tm, 0) * t * t + slot
        ok &= np.asarray(flat_valid.cpu())[flat]
        self.voxel_ray = torch.as_tensor(flat, device=device)
        self.voxel_ok = torch.as_tensor(ok, device=device)
        self.voxel_t = torch.as_tensor(np.linalg.norm(centres - o, axis=1), dtype=f32, device=device)
        self.T_ws = torch.as_tensor(T_ws, dtype=f32, device=device)
        self.ws_size = torch.as_tensor(size, dtype=f32, device=device)
        self.dirs_valid = self.dirs.reshape(-1, 3)[self.ray_index]
        """(R, 3) directions of the valid rays, world frame."""
        self.dz_valid = self.dz.reshape(-1)[self.ray_index]
        # ray origin and directions in grid units: g = (R_ws^T (p - t_ws) + size / 2) / res
        Rws = torch.as_tensor(T_ws[:3, :3], dtype=f32, device=device)
        self.g_origin = ((self.origin - self.T_ws[:3, 3]) @ Rws + self.ws_size / 2) / self.res
        self.g_dir = ((self.dirs_valid @ Rws) / self.res).T.contiguous()  # (3, R)

    # ---------------------------------------------------------------- culling
    def _tile_rects(self, pts: torch.Tensor) -> torch.Tensor:
        """Tile ranges (N, P, 4) = (tu0, tu1, tv0, tv1), inclusive, of bounding points (N, P, k, 3).

        Empty ranges (tu1 < tu0) where no ray lies inside the projected bounds; the whole grid
        where a bounding point is behind or too near the camera.
        """
        pc = (pts - self.origin) @ self.R_wc  # camera frame
        z = pc[..., 2]
        near = (z < 1e-3).any(dim=-1)
        zs = z.clamp(min=1e-3)
        u = self.fx * pc[..., 0] / zs + self.cx
        v = self.fy * pc[..., 1] / zs + self.cy
        t = self.cfg.tile
        iu0 = torch.ceil((u.min(-1).values - self.u0) / self.stride)
        iu1 = torch.floor((u.max(-1).values - self.u0) / self.stride)
        iv0 = torch.ceil((v.min(-1).values - self.v0) / self.stride)
        iv1 = torch.floor((v.max(-1).values - self.v0) / self.stride)
        nu, nv = self.tu * t, self.tv * t
        empty = (iu1 < 0) | (iv1 < 0) | (iu0 > nu - 1) | (iv0 > nv - 1) | (iu1 < iu0) | (iv1 < iv0)
        tu0 = (iu0.clamp(0, nu - 1) // t).long()
        tu1 = (iu1.clamp(0, nu - 1) // t).long()
        tv0 = (iv0.clamp(0, nv - 1) // t).long()
        tv1 = (iv1.clamp(0, nv - 1) // t).long()
        tu0 = torch.where(near, 0, tu0)
        tv0 = torch.where(near, 0, tv0)
        tu1 = torch.where(near, self.tu - 1, torch.where(empty, -1, tu1))
        tv1 = torch.where(near, self.tv - 1, tv1)
        return torch.stack([tu0, tu1, tv0, tv1], -1)

    def _pairs(
        self, rects: torch.Tensor, on: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(env, primitive, compact tile) index triples of every primitive-tile overlap."""
        au = torch.arange(self.tu, device=self.device)
        av = torch.arange(self.tv, device=self.device)
        mu = (au >= rects[..., 0:1]) & (au <= rects[..., 1:2])  # (N, P, Tu)
        mv = (av >= rects[..., 2:3]) & (av <= rects[..., 3:4])  # (N, P, Tv)
        m = (mv[..., :, None] & mu[..., None, :]).reshape(*on.shape, -1) & on[..., None]
        m &= (self.tile_map >= 0)[None, None]
        n, p, g = torch.nonzero(m, as_tuple=True)
        return n, p, self.tile_map[g]

    def cast(self, prims: DynamicPrimitives) -> torch.Tensor:
        """Noise-free first-hit distance along every ray, (N, T, S) [m] (``inf`` = no return)."""
        N = prims.cap_p0.shape[0]
        S = self.dirs.shape[1]
        inv_depth = self.s_static[None].expand(N, -1, -1).reshape(N * self.n_tiles, S).clone()
        cube = _CUBE.to(self.device)
        groups = []
        if prims.cap_p0.shape[1]:
            r = prims.cap_r[..., None, None]
            pts = torch.cat([prims.cap_p0[:, :, None] + cube * r, prims.cap_p1[:, :, None] + cube * r], 2)
            groups.append(("cap", pts, prims.cap_on))
        if prims.box_c.shape[1]:
            local = cube[None, None] * prims.box_h[:, :, None, :]  # (N, B, 8, 3)
            off = torch.einsum("nbij,nbkj->nbki", prims.box_R, local)
            groups.append(("box", prims.box_c[:, :, None] + off, prims.box_on))
        if prims.prism.shape[1]:
            pr = prims.prism
            rad = torch.stack([pr[..., 4] + pr[..., 6], pr[..., 5] + pr[..., 6]], -1)
            c, s = pr[..., 2:3], pr[..., 3:4]
            lx, ly = cube[:, 0] * rad[..., 0:1], cube[:, 1] * rad[..., 1:2]
            pts = torch.stack(
                [
                    pr[..., 0:1] + c * lx - s * ly,
                    pr[..., 1:2] + s * lx + c * ly,
                    pr[..., 7:8] + cube[:, 2] * pr[..., 8:9],
                ],
                -1,
            )
            groups.append(("pbox", pts, prims.prism_on & ~prims.prism_cyl))
            groups.append(("pcyl", pts, prims.prism_on & prims.prism_cyl))
        o = self.origin
        chunk = max(self.cfg.max_pair_rays // S, 1)
        for kind, pts, on in groups:
            if not bool(on.any()):
                continue
            n_idx, p_idx, t_idx = self._pairs(self._tile_rects(pts), on)
            for a in range(0, int(n_idx.numel()), chunk):
                n, p, ti = n_idx[a : a + chunk], p_idx[a : a + chunk], t_idx[a : a + chunk]
                dx, dy, dz = self.planes[0][ti], self.planes[1][ti], self.planes[2][ti]
                if kind == "cap":
                    sh = fan_capsule(o, dx, dy, dz, prims.cap_p0[n, p], prims.cap_p1[n, p], prims.cap_r[n, p])
                elif kind == "box":
                    sh = fan_obb(o, dx, dy, dz, prims.box_c[n, p], prims.box_R[n, p], prims.box_h[n, p])
                elif kind == "pbox":
                    sh = fan_prism_box(o, dx, dy, dz, prims.prism[n, p])
                else:
                    sh = fan_prism_cylinder(o, dx, dy, dz, prims.prism[n, p])
                row = (n * self.n_tiles + ti)[:, None].expand(-1, S)
                inv_depth.scatter_reduce_(0, row, sh, reduce="amax")
        return (1.0 / inv_depth).reshape(N, self.n_tiles, S)

    # ---------------------------------------------------------------- sensing
    def _returns(self, t_clean: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Noisy return distance along each valid ray (N, R) [m] and whether there is a return (N, R) bool."""
        N = t_clean.shape[0]
        t = t_clean.reshape(N, -1).index_select(1, self.ray_index)
        dz = self.dz_valid
        cam = self.cam
        zmin, zmax = cam.range_m
        z = t * dz
        noise = torch.randn(z.shape, generator=gen, device=z.device, dtype=z.dtype)
        u = torch.rand(z.shape, generator=gen, device=z.device, dtype=z.dtype)
        z = torch.addcmul(z, cam.noise_base_m + cam.noise_quadratic * z * z, noise)
        if cam.speckle > 0:  # a few pixels: index them instead of a masked select over every ray
            sp = torch.nonzero((u >= cam.dropout) & (u < cam.dropout + cam.speckle), as_tuple=True)
            z = z.index_put(sp, zmin + (u[sp] - cam.dropout) * ((zmax - zmin) / cam.speckle))
        ret = (u >= cam.dropout) & (z >= zmin) & (z <= zmax)  # False for NaN / inf
        return z / dz, ret

    def points(self, t_clean: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """Noisy returns (N, R, 3) world frame [m] (non-finite rows: no return) of the valid rays."""
        return self.points_of(*self._returns(t_clean, gen))

    def points_of(self, tn: torch.Tensor, ret: torch.Tensor) -> torch.Tensor:
        """World-frame points (N, R, 3) [m] of return distances ``tn`` where ``ret`` (:meth:`returns`);
        non-finite rows where there is no return."""
        return self.origin + (tn / ret)[..., None] * self.dirs_valid  # x / False = inf

    def returns(self, t_clean: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """One frame's noise draw: return distance along each valid ray (N, R) [m] and whether there is
        a return (N, R) bool, for :meth:`points_of` and :meth:`voxel_indices_of` to share."""
        return self._returns(t_clean, gen)

    def voxel_indices(self, t_clean: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Voxel of each noisy return: ``ok`` (N, R) bool (a return inside the workspace box) and flat
        indices (N, R) long (valid where ok). Works in grid units, one axis at a time (no (N, R, 3))."""
        return self.voxel_indices_of(*self._returns(t_clean, gen))

    def voxel_indices_of(self, tn: torch.Tensor, ret: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`voxel_indices` of the returns of one draw (:meth:`returns`)."""
        ok = ret.clone()
        nx, ny, nz = self.grid_shape
        flat = torch.zeros_like(tn)
        for axis, (n, mul) in enumerate(((nx, ny * nz), (ny, nz), (nz, 1))):
            g = torch.addcmul(self.g_origin[axis], tn, self.g_dir[axis]).floor_()
            ok &= g.clamp(0, n - 1) == g  # False for NaN
            flat.add_(g, alpha=mul)
        flat = torch.nan_to_num(flat, nan=0.0, posinf=0.0, neginf=0.0) * ok
        return ok, flat.long()

    def visible(self, t_clean: torch.Tensor) -> torch.Tensor:
        """(N, V) bool: voxel centres in the line of sight of this camera (in front of the first hit
        along the ray through the centre, or within half a voxel behind it) and within range."""
        N = t_clean.shape[0]
        th = t_clean.reshape(N, -1).index_select(1, self.voxel_ray)
        return self.voxel_ok[None] & (self.voxel_t[None] <= th + self.res / 2)
