"""Point cloud -> occupancy grid of the workspace box (numpy, torch and warp variants).

A point p (world frame) falls in voxel ``idx = floor((R_world_ws^T (p - t_world_ws) + size/2) / res)``
(the inverse of the voxel-centre rule of ``docs/interfaces.md``). Points outside the box and
non-finite points are dropped. A voxel is occupied (1.0) when it holds at least ``min_points`` points.

All three backends give the same grid (tests compare them with a brute-force loop); ``warp`` is the
fastest on the CPU for camera-sized clouds (one 640 x 480 frame), ``torch`` runs on CUDA.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.transforms import make_transform

if TYPE_CHECKING:
    import torch

    from toolaware_core.workcell.schema import CameraConfig, Workcell

UNSEEN = -1.0
"""Observation-grid value of a cell no camera saw this frame (1 = a return in it, 0 = seen free)."""

Backend = Literal["numpy", "torch", "warp"]
BACKENDS: tuple[Backend, ...] = ("numpy", "torch", "warp")


@dataclass(frozen=True)
class VoxelGridSpec:
    """Geometry of the workspace grid."""

    T_world_workspace: np.ndarray
    """(4, 4) pose of the workspace box centre in the world."""
    size: tuple[float, float, float]
    """Box edge lengths [m]."""
    resolution: float
    """Voxel edge length [m]."""
    shape: tuple[int, int, int]
    """Grid shape (nx, ny, nz)."""

    @staticmethod
    def from_workcell(wc: Workcell) -> VoxelGridSpec:
        """The grid of ``wc.workspace``."""
        ws = wc.workspace
        return VoxelGridSpec(make_transform(ws.pose.xyz, ws.pose.rpy), ws.size, ws.resolution, ws.grid_shape)

    def voxel_centres(self) -> np.ndarray:
        """(nx, ny, nz, 3) voxel centres, world frame [m]."""
        axes = [(-s / 2 + (np.arange(n) + 0.5) * self.resolution) for s, n in zip(self.size, self.shape)]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        R, t = self.T_world_workspace[:3, :3], self.T_world_workspace[:3, 3]
        return g @ R.T + t


def voxelize_numpy(points: np.ndarray, spec: VoxelGridSpec, min_points: int = 1) -> np.ndarray:
    """Reference voxelization: (N, 3) world points -> (nx, ny, nz) float32 occupancy in {0, 1}."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    R, t = spec.T_world_workspace[:3, :3], spec.T_world_workspace[:3, 3]
    with np.errstate(invalid="ignore", over="ignore"):
        local = (pts - t) @ R + np.asarray(spec.size) / 2
        f = np.floor(local / spec.resolution)
    shape = np.asarray(spec.shape)
    ok = np.all(np.isfinite(f), axis=1) & np.all(f >= 0, axis=1) & np.all(f < shape, axis=1)
    idx = f[ok].astype(np.int64)
    flat = (idx[:, 0] * shape[1] + idx[:, 1]) * shape[2] + idx[:, 2]
    counts = np.bincount(flat, minlength=int(np.prod(shape)))
    return (counts >= min_points).astype(np.float32).reshape(spec.shape)


def voxelize_torch(points: torch.Tensor, spec: VoxelGridSpec, min_points: int = 1) -> torch.Tensor:
    """Torch voxelization on the points' device: (N, 3) -> (nx, ny, nz) float32 occupancy."""
    import torch

    dev, dt = points.device, points.dtype
    T = torch.as_tensor(spec.T_world_workspace, dtype=dt, device=dev)
    half = torch.as_tensor(spec.size, dtype=dt, device=dev) / 2
    local = (points.reshape(-1, 3) - T[:3, 3]) @ T[:3, :3] + half
    f = torch.floor(local / spec.resolution)
    shape = torch.as_tensor(spec.shape, device=dev)
    ok = torch.isfinite(f).all(dim=1) & (f >= 0).all(dim=1) & (f < shape).all(dim=1)
    idx = f[ok].long()
    flat = (idx[:, 0] * spec.shape[1] + idx[:, 1]) * spec.shape[2] + idx[:, 2]
    n = spec.shape[0] * spec.shape[1] * spec.shape[2]
    counts = torch.bincount(flat, minlength=n)
    return (counts >= min_points).to(torch.float32).reshape(spec.shape)


_WARP_KERNEL = None


def _warp_kernel():  # noqa: ANN202 - a warp kernel object
    """Build (once) the warp scatter kernel; imports warp lazily (it prints on init)."""
    global _WARP_KERNEL
    if _WARP_KERNEL is not None:
        return _WARP_KERNEL
    import warp as wp

    from toolaware_core.warp_setup import load_warp

    load_warp()  # quiet, initialized once

    @wp.kernel
    def voxel_count(
        points: wp.array(dtype=wp.vec3),  # type: ignore[valid-type]
        R_ws_world: wp.mat33,
        t_world_ws: wp.vec3,
        half: wp.vec3,
        inv_res: float,
        nx: int,
        ny: int,
        nz: int,
        counts: wp.array(dtype=wp.int32),  # type: ignore[valid-type]
        bad: wp.array(dtype=wp.int32),  # type: ignore[valid-type]
    ) -> None:
        i = wp.tid()
        p = points[i]
        if not wp.isfinite(p):
            wp.atomic_add(bad, 0, 1)
        local = R_ws_world * (p - t_world_ws) + half
        fx = local[0] * inv_res
        fy = local[1] * inv_res
        fz = local[2] * inv_res
        # Written so that NaN fails every comparison and is dropped.
        if fx >= 0.0 and fx < float(nx) and fy >= 0.0 and fy < float(ny) and fz >= 0.0 and fz < float(nz):
            wp.atomic_add(counts, (int(fx) * ny + int(fy)) * nz + int(fz), 1)

    @wp.kernel
    def voxel_mark(
        points: wp.array(dtype=wp.vec3),  # type: ignore[valid-type]
        R_ws_world: wp.mat33,
        t_world_ws: wp.vec3,
        half: wp.vec3,
        inv_res: float,
        nx: int,
        ny: int,
        nz: int,
        grid: wp.array(dtype=wp.uint8),  # type: ignore[valid-type]
        bad: wp.array(dtype=wp.int32),  # type: ignore[valid-type]
    ) -> None:
        # min_points == 1: a plain store (every writer writes 1, so the race is benign), no atomics.
        i = wp.tid()
        p = points[i]
        if not wp.isfinite(p):
            wp.atomic_add(bad, 0, 1)
        local = R_ws_world * (p - t_world_ws) + half
        fx = local[0] * inv_res
        fy = local[1] * inv_res
        fz = local[2] * inv_res
        if fx >= 0.0 and fx < float(nx) and fy >= 0.0 and fy < float(ny) and fz >= 0.0 and fz < float(nz):
            grid[(int(fx) * ny + int(fy)) * nz + int(fz)] = wp.uint8(1)

    _WARP_KERNEL = (voxel_count, voxel_mark)
    return _WARP_KERNEL


class Voxelizer:
    """Reusable voxelizer for one workspace grid.

    Args:
        spec: the grid (``VoxelGridSpec.from_workcell(wc)``).
        backend: ``warp`` (CPU, fastest), ``numpy`` (reference) or ``torch`` (any device).
        min_points: points a voxel needs to count as occupied.
    """

    def __init__(self, spec: VoxelGridSpec, backend: Backend = "warp", min_points: int = 1) -> None:
        if backend not in BACKENDS:
            raise ToolawareError(f"voxelizer backend: got {backend!r}; allowed: {list(BACKENDS)}")
        if min_points < 1:
            raise ToolawareError(f"voxelizer min_points: got {min_points}; allowed: an integer >= 1")
        self.spec = spec
        self.backend: Backend = backend
        self.min_points = min_points
        self._counts = None
        self.last_nonfinite = 0
        """Non-finite points seen by the last call (they are dropped from the grid)."""
        if backend == "warp":
            import warp as wp

            count_k, mark_k = _warp_kernel()
            self._wp = wp
            n = int(np.prod(spec.shape))
            if min_points == 1:
                self._kernel = mark_k
                self._counts = wp.zeros(n, dtype=wp.uint8, device="cpu")
            else:
                self._kernel = count_k
                self._counts = wp.zeros(n, dtype=wp.int32, device="cpu")
            self._bad: Any = wp.zeros(1, dtype=wp.int32, device="cpu")
            R, t = spec.T_world_workspace[:3, :3], spec.T_world_workspace[:3, 3]
            self._R = wp.mat33(*R.T.astype(np.float32).ravel())
            self._t = wp.vec3(*t.astype(np.float32))
            self._half = wp.vec3(*(np.asarray(spec.size, np.float32) / 2))

    @staticmethod
    def for_workcell(wc: Workcell, backend: Backend = "warp", min_points: int = 1) -> Voxelizer:
        """A voxelizer of ``wc``'s workspace grid."""
        return Voxelizer(VoxelGridSpec.from_workcell(wc), backend, min_points)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points [m] -> (nx, ny, nz) float32 occupancy in {0, 1}."""
        if self.backend == "numpy":
            pts = np.asarray(points).reshape(-1, 3)
            self.last_nonfinite = int((~np.all(np.isfinite(pts), axis=1)).sum())
            return voxelize_numpy(pts, self.spec, self.min_points)
        if self.backend == "torch":
            import torch

            t = torch.as_tensor(np.asarray(points, np.float32).reshape(-1, 3))
            self.last_nonfinite = int((~torch.isfinite(t).all(dim=1)).sum())
            return voxelize_torch(t, self.spec, self.min_points).numpy()
        return self._warp(points)

    def _warp(self, points: np.ndarray) -> np.ndarray:
        wp = self._wp
        pts = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        counts = self._counts
        assert counts is not None
        counts.zero_()
        self._bad.zero_()
        if len(pts):
            arr = wp.array(pts, dtype=wp.vec3, device="cpu", copy=False)
            nx, ny, nz = self.spec.shape
            wp.launch(
                self._kernel,
                dim=len(pts),
                inputs=[
                    arr,
                    self._R,
                    self._t,
                    self._half,
                    1.0 / self.spec.resolution,
                    nx,
                    ny,
                    nz,
                    counts,
                    self._bad,
                ],
                device="cpu",
            )
        self.last_nonfinite = int(self._bad.numpy()[0])
        c = counts.numpy()
        return (c >= self.min_points).astype(np.float32).reshape(self.spec.shape)


def depth_to_points(depth: np.ndarray, camera: CameraConfig, pixel_stride: int = 1) -> np.ndarray:
    """Unproject a depth image into world points.

    Args:
        depth: (H, W) float depth along the optical z axis [m]; 0 or negative marks no return.
        camera: the camera (pose T_world_camera, intrinsics from its fov or ``intrinsics``).
        pixel_stride: unproject only every k-th row and column (the pixels (k i, k j)).

    Returns:
        (M, 3) float32 world points of the pixels with depth > 0 (NaN/inf depths are kept, as NaN
        points, so the controller can flag them).
    """
    d = np.asarray(depth, np.float32)
    w, h = camera.resolution
    if d.shape != (h, w):
        raise ToolawareError(f"depth shape: got {d.shape}; allowed: ({h}, {w}) for camera {camera.name!r}")
    if int(pixel_stride) != pixel_stride or pixel_stride < 1:
        raise ToolawareError(f"pixel_stride: got {pixel_stride!r}; allowed: an integer >= 1")
    k = int(pixel_stride)
    fx, fy, cx, cy = camera.focal_lengths()
    d = d[::k, ::k]
    v, u = np.nonzero(~(d <= 0))  # keeps NaN pixels
    z = d[v, u]
    v, u = v * k, u * k
    pc = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
    T = make_transform(camera.pose.xyz, camera.pose.rpy)
    return (pc @ T[:3, :3].T.astype(np.float32) + T[:3, 3].astype(np.float32)).astype(np.float32)


_DEPTH_KERNEL = None
_RAY_REC: Any = None


def _depth_kernel() -> Any:
    """Build (once) the warp kernel of :class:`DepthVoxelizer` and its per-pixel record type."""
    global _DEPTH_KERNEL, _RAY_REC
    if _DEPTH_KERNEL is not None:
        return _DEPTH_KERNEL
    import warp as wp

    from toolaware_core.warp_setup import load_warp

    load_warp()  # quiet, initialized once
    # per-pixel record: z_in, z_out [m], ray (3) [voxels per m of depth], padding
    _RAY_REC = wp.types.vector(length=6, dtype=wp.float32)

    @wp.kernel
    def depth_mark(
        depth: wp.array(dtype=float),  # type: ignore[valid-type]
        pix: wp.array(dtype=wp.int32),  # type: ignore[valid-type]
        rec: wp.array(dtype=_RAY_REC),  # type: ignore[valid-type]
        origin: wp.vec3,
        nx: int,
        ny: int,
        nz: int,
        grid: wp.array(dtype=wp.uint8),  # type: ignore[valid-type]
    ) -> None:
        # One thread per pixel whose ray crosses the box (the others can mark nothing). One packed
        # record per pixel (fewer address computations: this loop is bound by per-element overhead).
        i = wp.tid()
        z = depth[pix[i]]
        r = rec[i]
        if z > 0.0 and z >= r[0] and z <= r[1]:
            fx = origin[0] + z * r[2]
            fy = origin[1] + z * r[3]
            fz = origin[2] + z * r[4]
            if fx >= 0.0 and fx < float(nx) and fy >= 0.0 and fy < float(ny) and fz >= 0.0 and fz < float(nz):
                grid[(int(fx) * ny + int(fy)) * nz + int(fz)] = wp.uint8(1)

    _DEPTH_KERNEL = (depth_mark, _RAY_REC)
    return _DEPTH_KERNEL


def count_nonfinite(a: np.ndarray) -> int:
    """Number of NaN / infinite values of a float array; a max and a min when there are none (NaN
    propagates through both, +inf shows in the max, -inf in the min; 4x cheaper than a sum)."""
    if a.size == 0:
        return 0
    with np.errstate(over="ignore", invalid="ignore"):
        if np.isfinite(a.max()) and np.isfinite(a.min()):
            return 0
    return int(a.size - np.count_nonzero(np.isfinite(a)))


def auto_pixel_stride(spec: VoxelGridSpec, camera: CameraConfig, rays_per_voxel: float = 4.0) -> int:
    """The largest pixel stride whose ray spacing at the workspace corner farthest from the camera is
    at most ``resolution / rays_per_voxel`` (so each voxel width is still crossed by that many rays
    there, and by more nearer the camera); at least 1."""
    fx, fy, _, _ = camera.focal_lengths()
    f = min(fx, fy)
    half = np.asarray(spec.size) / 2
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    corners_ws = signs * half
    T = spec.T_world_workspace
    corners = corners_ws @ T[:3, :3].T + T[:3, 3]
    d_max = float(np.linalg.norm(corners - np.asarray(camera.pose.xyz), axis=1).max())
    spacing = d_max / f  # metres between neighbouring rays at d_max
    return max(1, int(np.floor(spec.resolution / rays_per_voxel / spacing)))


class DepthVoxelizer:
    """Voxelization straight from a depth image of a fixed camera (an organized cloud).

    Per pixel the ray in voxel units and the depth interval in which it crosses the workspace box
    are computed once, so each frame costs two comparisons for pixels that look past the box and a
    multiply-add for the others. Gives the same grid as unprojecting the image with
    :func:`depth_to_points` and calling :class:`Voxelizer` (a test checks it).

    With ``pixel_stride`` k > 1 only every k-th row and column is used (the pixels (k i, k j)), which
    is the same as voxelizing the image decimated so; :func:`auto_pixel_stride` picks the largest k
    that keeps enough rays per voxel.

    Args:
        spec: the grid.
        camera: the camera (resolution, intrinsics, pose T_world_camera).
        backend: ``warp`` (CPU) or ``torch`` (``device``).
        device: torch device for the torch backend.
        pixel_stride: use every k-th row and column (1: every pixel).
    """

    def __init__(
        self,
        spec: VoxelGridSpec,
        camera: CameraConfig,
        backend: Backend = "warp",
        device: str = "cpu",
        pixel_stride: int = 1,
    ) -> None:
        if backend not in ("warp", "torch"):
            raise ToolawareError(f"depth voxelizer backend: got {backend!r}; allowed: 'warp', 'torch'")
        if int(pixel_stride) != pixel_stride or pixel_stride < 1:
            raise ToolawareError(f"pixel_stride: got {pixel_stride!r}; allowed: an integer >= 1")
        self.spec, self.camera, self.backend = spec, camera, backend
        self.pixel_stride = k = int(pixel_stride)
        w, h = camera.resolution
        fx, fy, cx, cy = camera.focal_lengths()
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        rays_cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
        T_ws_cam = np.linalg.inv(spec.T_world_workspace) @ make_transform(camera.pose.xyz, camera.pose.rpy)
        half = np.asarray(spec.size) / 2
        self.origin = (T_ws_cam[:3, 3] + half) / spec.resolution  # camera centre, voxel units
        self.rays = rays_cam @ T_ws_cam[:3, :3].T / spec.resolution  # per unit depth, voxel units
        n = np.asarray(spec.shape, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (0.0 - self.origin) / self.rays, (n - self.origin) / self.rays
        z_in = np.nanmax(np.minimum(t1, t2), axis=1)
        z_out = np.nanmin(np.maximum(t1, t2), axis=1)
        eps = 1e-4  # a little slack: the cell test below is exact
        self.z_in = np.maximum(z_in - eps, 0.0)
        self.z_out = np.where(z_out + eps > self.z_in, z_out + eps, -1.0)
        if k > 1:  # pixels off the stride never mark a voxel
            off = ((v % k != 0) | (u % k != 0)).reshape(-1)
            self.z_out[off] = -1.0
        self.shape = (h, w)
        self.n_rays = int(np.count_nonzero(self.z_out >= self.z_in))
        """Pixels whose ray crosses the workspace box (the warp kernel visits only these)."""
        self.last_nonfinite = 0
        """Non-finite depths seen by the last call (they are dropped)."""
        if backend == "warp":
            import warp as wp

            self._wp = wp
            kernel, ray_rec = _depth_kernel()
            sel = np.nonzero(self.z_out >= self.z_in)[0]  # pixels whose ray crosses the box
            rec = np.zeros((len(sel), 6), np.float32)
            rec[:, 0], rec[:, 1], rec[:, 2:5] = self.z_in[sel], self.z_out[sel], self.rays[sel]
            # the grid is shared with warp: zeroed and read in numpy
            self._grid_np = np.zeros(int(np.prod(spec.shape)), np.uint8)
            self._grid: Any = wp.array(self._grid_np, dtype=wp.uint8, device="cpu", copy=False)
            self._pix: Any = wp.array(sel.astype(np.int32), dtype=wp.int32, device="cpu")
            self._rec: Any = wp.array(rec, dtype=ray_rec, device="cpu")
            self._o = wp.vec3(*self.origin.astype(np.float32))
            self._launch: Any = None
            if self.n_rays:
                nx, ny, nz = spec.shape
                d0 = wp.zeros(h * w, dtype=float, device="cpu")
                inputs = [d0, self._pix, self._rec, self._o, nx, ny, nz, self._grid]
                # recorded once: a replay skips most of wp.launch's per-call argument packing
                self._launch = wp.launch(
                    kernel, dim=self.n_rays, inputs=inputs, device="cpu", record_cmd=True
                )
        else:
            import torch

            self._t = {
                k: torch.as_tensor(v, dtype=torch.float32, device=device)
                for k, v in (
                    ("z_in", self.z_in),
                    ("z_out", self.z_out),
                    ("ray", self.rays),
                    ("o", self.origin),
                )
            }

    def __call__(self, depth: Any) -> Any:
        """(H, W) depth [m] (numpy; a torch tensor for the torch backend) -> (nx, ny, nz) float32 grid."""
        if self.backend == "torch":
            return self._torch(depth)
        wp = self._wp
        d = np.ascontiguousarray(np.asarray(depth, dtype=np.float32))
        if d.shape != self.shape:
            raise ToolawareError(
                f"depth shape: got {d.shape}; allowed: {self.shape} for camera {self.camera.name!r}"
            )
        self._grid_np.fill(0)
        self.last_nonfinite = count_nonfinite(d)
        if self._launch is not None:
            self._launch.set_param_at_index(0, wp.array(d.reshape(-1), dtype=float, device="cpu", copy=False))
            self._launch.launch()
        return self._grid_np.astype(np.float32).reshape(self.spec.shape)

    def _torch(self, depth: Any) -> Any:
        import torch

        t = self._t
        z = torch.as_tensor(depth, dtype=torch.float32, device=t["ray"].device).reshape(-1)
        self.last_nonfinite = int((~torch.isfinite(z)).sum())
        ok = (z > 0) & (z >= t["z_in"]) & (z <= t["z_out"])
        f = torch.floor(t["o"] + z[ok, None] * t["ray"][ok])
        shape = torch.as_tensor(self.spec.shape, device=z.device)
        inside = (f >= 0).all(dim=1) & (f < shape).all(dim=1)
        idx = f[inside].long()
        flat = (idx[:, 0] * self.spec.shape[1] + idx[:, 1]) * self.spec.shape[2] + idx[:, 2]
        grid = torch.zeros(int(np.prod(self.spec.shape)), dtype=torch.float32, device=z.device)
        grid[flat] = 1.0
        return grid.reshape(self.spec.shape)
