"""A camera frame of boxes cast analytically in numpy (no MuJoCo): for benchmarks on any machine.

The workcell's box fixtures (cylinders by their bounding box) plus the given obstacle boxes are hit
by every pixel ray of the camera (slab method); the workcell noise model is applied. Used by
``toolaware bench control`` so that the CPU and CUDA numbers see the same 640 x 480 cloud.
"""

from __future__ import annotations

import numpy as np

from toolaware_core.geometry.transforms import make_transform
from toolaware_core.sim.camera import apply_noise, pixel_rays
from toolaware_core.workcell.schema import CameraConfig, Workcell


def _ray_box(origin: np.ndarray, dirs: np.ndarray, T_world_box: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(N,) entry distance along unit rays into an oriented box, inf where missed."""
    R, c = T_world_box[:3, :3], T_world_box[:3, 3]
    o = R.T @ (origin - c)
    d = dirs @ R
    half = size / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1, t2 = (-half - o) * inv, (half - o) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= np.maximum(tmin, 0.0)) & np.isfinite(tmin)
    return np.where(hit, np.maximum(tmin, 0.0), np.inf)


def synthetic_frame(
    wc: Workcell,
    boxes: list[tuple[np.ndarray, np.ndarray]],
    camera: CameraConfig | None = None,
    seed: int = 0,
    noise: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """(depth (H, W) [m], points (M, 3) float32 world) of fixtures + ``boxes`` [(T_world_box, size)]."""
    cam = camera or wc.cameras[0]
    T = make_transform(cam.pose.xyz, cam.pose.rpy)
    rays_cam = pixel_rays(cam)
    rays = rays_cam @ T[:3, :3].T
    items = [(make_transform(f.pose.xyz, f.pose.rpy), np.asarray(f.size, float)) for f in wc.fixtures]
    items += [(np.asarray(Tb, float), np.asarray(s, float)) for Tb, s in boxes]
    t = np.full(len(rays), np.inf)
    for Tb, s in items:
        t = np.minimum(t, _ray_box(T[:3, 3], rays, Tb, s))
    z = np.where(np.isfinite(t), t * rays_cam[:, 2], 0.0)
    w, h = cam.resolution
    z = z.reshape(h, w)
    lo, hi = cam.range_m
    depth = (
        apply_noise(z, cam, np.random.default_rng(seed)) if noise else np.where((z >= lo) & (z <= hi), z, 0)
    )
    zz = depth.reshape(-1)
    ok = zz > 0
    pc = rays_cam[ok] * (zz[ok] / rays_cam[ok, 2])[:, None]
    return depth.astype(np.float32), (pc @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
