"""Synthetic depth images and recorded clouds, for tests and dry runs without a camera.

:func:`render_box_depth` casts one ray per pixel of a workcell camera against axis-aligned boxes
(world frame) with the slab test, giving the depth image a camera would return; a recorded cloud
file (:func:`write_recorded_cloud`, read by
:class:`~toolaware_core.drivers.recorded.RecordedCloudSource`) holds its unprojected points.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolaware_core.geometry.transforms import make_transform
from toolaware_core.perception.voxelizer import depth_to_points
from toolaware_core.workcell.schema import CameraConfig, Workcell


def camera_rays(camera: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel rays of a camera.

    Returns:
        (origin (3,) world [m], directions (H, W, 3) world, scaled so that the optical-z component is 1:
        a hit at ray parameter s has depth s).
    """
    w, h = camera.resolution
    fx, fy, cx, cy = camera.focal_lengths()
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d_cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, float)], axis=-1)
    T_world_camera = make_transform(camera.pose.xyz, camera.pose.rpy)
    return T_world_camera[:3, 3], d_cam @ T_world_camera[:3, :3].T


def render_box_depth(camera: CameraConfig, boxes: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Depth image of axis-aligned boxes.

    Args:
        camera: the workcell camera (pose T_world_camera, intrinsics, resolution, range).
        boxes: (lo (3,), hi (3,)) corners of each box, world frame [m].

    Returns:
        (H, W) float32 depth along the optical axis [m]; 0 where no box is hit within ``range_m``.
    """
    o, d = camera_rays(camera)
    depth = np.full(d.shape[:2], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        for lo, hi in boxes:
            t0, t1 = (np.asarray(lo) - o) * inv, (np.asarray(hi) - o) * inv
            near = np.nanmax(np.minimum(t0, t1), axis=-1)
            far = np.nanmin(np.maximum(t0, t1), axis=-1)
            hit = (far >= near) & (far > 0)
            depth = np.where(hit, np.minimum(depth, np.maximum(near, 0.0)), depth)
    lo_r, hi_r = camera.range_m
    depth[(depth < lo_r) | (depth > hi_r)] = 0.0
    return depth.astype(np.float32)


def demo_boxes(workcell: Workcell) -> list[tuple[np.ndarray, np.ndarray]]:
    """The workcell's fixtures as axis-aligned boxes (their rotation ignored) plus one 0.15 m cube.

    The cube stands on the workspace floor, 0.25 m in front of the workspace centre along -y.
    Corners are world frame [m].
    """
    boxes = []
    for f in workcell.fixtures:
        c, half = np.asarray(f.pose.xyz, float), np.asarray(f.size, float) / 2
        boxes.append((c - half, c + half))
    ws = workcell.workspace
    floor = np.asarray(ws.pose.xyz, float) - np.array([0.0, 0.25, ws.size[2] / 2])
    boxes.append((floor - [0.075, 0.075, 0.0], floor + [0.075, 0.075, 0.15]))
    return boxes


def write_recorded_cloud(workcell: Workcell, path: str | Path, *, frames: int = 1) -> Path:
    """Write a recorded-cloud file (npz) of the workcell's first camera looking at :func:`demo_boxes`.

    Arrays: ``points`` (frames, N, 3) float32 world frame [m], ``stamps`` (frames,) [s] at the
    camera rate, ``camera`` (its name). A few hundred kB for a 640 x 480 camera subsampled by 4.
    """
    cam = workcell.cameras[0]
    depth = render_box_depth(cam, demo_boxes(workcell))
    pts = depth_to_points(depth, cam)[::4]
    stacked = np.repeat(pts[None], frames, axis=0)
    stamps = np.arange(frames) / cam.rate_hz
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, points=stacked, stamps=stamps, camera=np.array(cam.name))
    return path
