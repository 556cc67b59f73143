"""Which voxel centres the cameras saw this frame: the "seen" half of the observation grid.

A perception model with ``PerceptionConfig.visibility_input`` reads an *observation grid*: 1 = a
return in the cell, 0 = the cell's centre was seen and holds no return, ``UNSEEN`` (-1) = no camera
saw it (behind a surface, out of view or out of range). The batched world builds it from its clean
rays (``WorldObs.voxels``); at run time the controller builds it here, from what the camera delivers:

- :class:`DepthVisibility`: a depth image of a fixed workcell camera. Each voxel centre's pixel and its
  distance from the camera are computed once; per frame a centre is seen when it lies in range and no
  farther than the measured distance along its pixel's ray plus half a cell (the batched world's rule,
  ``DepthCamera.visible``).
- :class:`PointsVisibility`: a world-frame cloud (the real loop's input). The points are z-buffered in
  each workcell camera at a coarse pixel size (so a decimated cloud leaves no holes) and the centres are
  tested against the nearest depth of their coarse pixel; the union over the cameras is "seen".

A pixel without a return counts as *not seen* here, while the world's clean ray that hits nothing sees
to infinity: on a real sensor a missing return is as often an edge, a shadow or a dark surface as free
space, and keeping the memory of a cell is the safe error.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.perception.voxelizer import UNSEEN, VoxelGridSpec

if TYPE_CHECKING:
    import torch

    from toolaware_core.workcell.schema import CameraConfig


def observation_grid(occupancy: Any, seen: Any) -> Any:
    """(nx, ny, nz) observation grid from an occupancy grid (1 = a return) and a ``seen`` bool grid of the
    same shape (numpy or torch): cells neither seen nor occupied become ``UNSEEN``."""
    if isinstance(occupancy, np.ndarray):
        return np.where(seen | (occupancy > 0.5), occupancy, np.float32(UNSEEN)).astype(np.float32)
    import torch

    s = torch.as_tensor(seen, device=occupancy.device)
    return torch.where(s | (occupancy > 0.5), occupancy, UNSEEN)


def _centre_projection(spec: VoxelGridSpec, camera: CameraConfig) -> tuple[np.ndarray, ...]:
    """Per voxel centre: pixel column u, row v (float), optical depth z [m] and distance from the camera
    centre t [m]; and the camera's (fx, fy, cx, cy)."""
    T = make_transform(camera.pose.xyz, camera.pose.rpy)
    c = spec.voxel_centres().reshape(-1, 3)
    pc = (c - T[:3, 3]) @ T[:3, :3]  # optical frame: x right, y down, z forward
    fx, fy, cx, cy = camera.focal_lengths()
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = fx * pc[:, 0] / z + cx
        v = fy * pc[:, 1] / z + cy
    return u, v, z, np.linalg.norm(pc, axis=1), np.array([fx, fy, cx, cy])


class DepthVisibility:
    """Seen voxel centres of one depth image of a fixed camera.

    Args:
        spec: the grid.
        camera: the camera (resolution, intrinsics, pose T_world_camera, ``range_m``).
        device: torch device when called with torch tensors (numpy in, numpy out otherwise).
    """

    def __init__(self, spec: VoxelGridSpec, camera: CameraConfig, device: str = "cpu") -> None:
        self.spec, self.camera = spec, camera
        w, h = camera.resolution
        self.shape = (h, w)
        u, v, z, t, (fx, fy, cx, cy) = _centre_projection(spec, camera)
        iu, iv = np.floor(u + 0.5), np.floor(v + 0.5)
        zmin, zmax = camera.range_m
        ok = np.isfinite(iu) & np.isfinite(iv) & (z >= zmin) & (z <= zmax)
        ok &= (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        self.pixel = np.where(ok, iv * w + iu, 0).astype(np.int64)
        """(M,) flat pixel index of each voxel centre (valid where ``in_view``)."""
        self.in_view = ok
        """(M,) bool: the centre projects into the image, in range."""
        ray = np.sqrt(((iu - cx) / fx) ** 2 + ((iv - cy) / fy) ** 2 + 1.0)
        self.ray_scale = np.where(ok, ray, 0.0)
        """(M,) distance along the centre's pixel ray per metre of optical depth."""
        self.t_centre = t
        """(M,) distance of the centre from the camera [m]."""
        self.half_cell = spec.resolution / 2
        self._torch: dict[str, Any] | None = None
        self._device = device

    def __call__(self, depth: Any) -> Any:
        """(H, W) depth [m] (0, negative or non-finite: no return) -> (nx, ny, nz) bool seen grid
        (numpy for numpy input, a torch tensor on ``device`` for a tensor)."""
        if isinstance(depth, np.ndarray):
            d = np.asarray(depth, np.float32)
            if d.shape != self.shape:
                raise ToolawareError(
                    f"depth shape: got {d.shape}; allowed: {self.shape} for camera {self.camera.name!r}"
                )
            zp = d.reshape(-1)[self.pixel]
            with np.errstate(invalid="ignore"):
                ret = np.isfinite(zp) & (zp > 0)
                seen = self.in_view & ret & (self.t_centre <= zp * self.ray_scale + self.half_cell)
            return seen.reshape(self.spec.shape)
        return self._seen_torch(depth)

    def _seen_torch(self, depth: torch.Tensor) -> torch.Tensor:
        import torch

        if self._torch is None:
            dev = torch.device(self._device)
            self._torch = {
                "pixel": torch.as_tensor(self.pixel, device=dev),
                "in_view": torch.as_tensor(self.in_view, device=dev),
                "ray": torch.as_tensor(self.ray_scale, dtype=torch.float32, device=dev),
                "t": torch.as_tensor(self.t_centre, dtype=torch.float32, device=dev),
            }
        k = self._torch
        if tuple(depth.shape) != self.shape:
            raise ToolawareError(
                f"depth shape: got {tuple(depth.shape)}; allowed: {self.shape} for camera {self.camera.name!r}"
            )
        zp = depth.reshape(-1).to(k["ray"]).index_select(0, k["pixel"])
        ret = torch.isfinite(zp) & (zp > 0)
        seen = k["in_view"] & ret & (k["t"] <= zp * k["ray"] + self.half_cell)
        return seen.reshape(self.spec.shape)


class PointsVisibility:
    """Seen voxel centres of a world-frame cloud, z-buffered in each of the given cameras.

    Args:
        spec: the grid.
        cameras: the cameras the cloud may come from (the union of what each saw is returned).
        pixel_block: full-resolution pixels per z-buffer pixel along each image axis (2: a 640 x 480
            camera buffers on 320 x 240 pixels, which a full-resolution cloud fills; a decimated cloud
            needs about its decimation, and the holes of a sparser one read as not seen).
    """

    def __init__(self, spec: VoxelGridSpec, cameras: list[CameraConfig], pixel_block: int = 2) -> None:
        if int(pixel_block) != pixel_block or pixel_block < 1:
            raise ToolawareError(f"pixel_block: got {pixel_block!r}; allowed: an integer >= 1")
        if not cameras:
            raise ToolawareError("cameras: got none; allowed: at least one workcell camera")
        self.spec, self.block = spec, int(pixel_block)
        self.half_cell = spec.resolution / 2
        self._cams = []
        for cam in cameras:
            w, h = cam.resolution
            bw, bh = -(-w // self.block), -(-h // self.block)
            u, v, z, _, _ = _centre_projection(spec, cam)
            zmin, zmax = cam.range_m
            with np.errstate(invalid="ignore"):
                iu, iv = np.floor(u / self.block), np.floor(v / self.block)
                ok = np.isfinite(iu) & np.isfinite(iv) & (z >= zmin) & (z <= zmax)
                ok &= (iu >= 0) & (iu < bw) & (iv >= 0) & (iv < bh) & (u < w) & (v < h)
            pix = np.where(ok, iv * bw + iu, 0).astype(np.int64)
            T = make_transform(cam.pose.xyz, cam.pose.rpy)
            fx, fy, cx, cy = cam.focal_lengths()
            self._cams.append((T, (fx, fy, cx, cy), (w, h, bw, bh), (zmin, zmax), pix, ok, z))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points (non-finite rows are dropped) -> (nx, ny, nz) bool seen grid: a centre is
        seen by a camera when it is in view and range and no deeper than half a cell behind the nearest
        point of its z-buffer pixel (a pixel without points sees nothing)."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        p = p[np.isfinite(p).all(axis=1)]
        seen = np.zeros(int(np.prod(self.spec.shape)), bool)
        for T, (fx, fy, cx, cy), (w, h, bw, bh), (zmin, zmax), pix, ok, zc in self._cams:
            pc = (p - T[:3, 3]) @ T[:3, :3]
            z = pc[:, 2]
            front = z > 1e-6
            pc, z = pc[front], z[front]
            u = fx * pc[:, 0] / z + cx
            v = fy * pc[:, 1] / z + cy
            keep = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (z >= zmin) & (z <= zmax)
            ib = (np.floor(v[keep] / self.block) * bw + np.floor(u[keep] / self.block)).astype(np.int64)
            nearest = np.full(bw * bh, np.inf)
            np.minimum.at(nearest, ib, z[keep])
            zb = nearest[pix]
            seen |= ok & np.isfinite(zb) & (zc <= zb + self.half_cell)
        return seen.reshape(self.spec.shape)
