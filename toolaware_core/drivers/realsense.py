"""Intel RealSense depth camera (``pip install toolaware[realsense]``) as a DepthSource.

Frames come through a small seam, :class:`FrameSource` (``wait_frame`` -> a depth image in metres
with a stamp on the loop clock), implemented by :class:`RealSensePipeline` (``pyrealsense2``,
imported only when it is built) and by :class:`ArrayFrameSource` (recorded or synthetic images),
so :class:`RealSenseDepthSource` runs the same code with or without a camera. Depth -> points uses
the workcell camera (``CameraConfig``: intrinsics, resolution, range and the pose T_world_camera)
through :func:`toolaware_core.perception.voxelizer.depth_to_points`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from toolaware_core.drivers.base import PointCloud
from toolaware_core.drivers.errors import CameraError, DriverNotInstalled
from toolaware_core.errors import ToolawareError
from toolaware_core.perception.voxelizer import depth_to_points
from toolaware_core.workcell.schema import CameraConfig, Workcell

REALSENSE_FPS = (6, 15, 30, 60, 90)
"""Depth frame rates a D435 offers at 640 x 480 [Hz]."""


@dataclass(frozen=True)
class DepthFrame:
    """One depth image."""

    depth: np.ndarray
    """(H, W) float32 depth along the optical z axis [m]; 0 = no return."""
    stamp: float
    """Capture time on the loop clock [s]."""


class FrameSource(Protocol):
    """Where depth images come from (a camera pipeline, a recording, a generator)."""

    def wait_frame(self, timeout_s: float) -> DepthFrame | None:
        """The next frame, or None if none came within ``timeout_s`` [s]."""
        ...

    def close(self) -> None:
        """Release the device."""
        ...


class ArrayFrameSource:
    """Depth images from memory, cycled; each is stamped with the clock when it is taken.

    Args:
        depths: (H, W) depth images [m].
        clock: the loop clock [s].
    """

    def __init__(self, depths: Sequence[np.ndarray], *, clock: Callable[[], float] = time.monotonic) -> None:
        if len(depths) == 0:
            raise CameraError("ArrayFrameSource: no depth images; allowed: at least one (H, W) array")
        self.depths = [np.asarray(d, np.float32) for d in depths]
        self.clock = clock
        self.index = 0

    def wait_frame(self, timeout_s: float) -> DepthFrame:
        """The next image (never waits)."""
        d = self.depths[self.index % len(self.depths)]
        self.index += 1
        return DepthFrame(d, self.clock())

    def close(self) -> None:
        """Nothing to release."""


class RealSensePipeline:
    """A ``pyrealsense2`` depth pipeline at the workcell camera's resolution.

    Args:
        camera: resolution and rate (the nearest offered rate at or above ``rate_hz`` is asked for).
        serial: device serial number (None: the first camera found).
        clock: the loop clock [s]; frame stamps are converted to it.

    Raises:
        DriverNotInstalled: pyrealsense2 is missing.
        CameraError: no camera, or it refuses the stream.
    """

    def __init__(
        self, camera: CameraConfig, *, serial: str | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError as e:
            raise DriverNotInstalled(
                f"the RealSense camera needs pyrealsense2 ({e}); pip install 'toolaware[realsense]'"
            ) from e
        self._rs, self.clock = rs, clock
        w, h = camera.resolution
        fps = next((f for f in REALSENSE_FPS if f >= camera.rate_hz), REALSENSE_FPS[-1])
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.depth, w, h, rs.format.z16, fps)
        self.pipeline = rs.pipeline()
        try:
            profile = self.pipeline.start(cfg)
        except RuntimeError as e:
            raise CameraError(
                f"RealSense {serial or '(first found)'}: cannot start depth {w}x{h} at {fps} Hz ({e});"
                " check the USB 3 connection and the camera's resolution in the workcell"
            ) from e
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        """Metres per z16 unit."""
        i = profile.get_stream(rs.stream.depth).as_video_stream_profile().get_intrinsics()
        self.intrinsics = (float(i.fx), float(i.fy), float(i.ppx), float(i.ppy))
        """(fx, fy, cx, cy) [px] of the device: copy them into ``CameraConfig.intrinsics``."""

    def wait_frame(self, timeout_s: float) -> DepthFrame | None:
        """The next depth frame in metres, stamped on the loop clock."""
        rs = self._rs
        ok, frames = self.pipeline.try_wait_for_frames(int(timeout_s * 1000))
        arrived = self.clock()
        if not ok:
            return None
        f = frames.get_depth_frame()
        depth = np.asanyarray(f.get_data()).astype(np.float32) * self.depth_scale
        stamp = arrived
        if f.get_frame_timestamp_domain() in (
            rs.timestamp_domain.global_time,
            rs.timestamp_domain.system_time,
        ):
            # milliseconds on the host's wall clock: move the age of the frame onto the loop clock
            stamp = arrived - max(0.0, time.time() - f.get_timestamp() / 1000.0)
        return DepthFrame(depth, stamp)

    def close(self) -> None:
        """Stop the pipeline."""
        self.pipeline.stop()


class RealSenseDepthSource:
    """World-frame clouds from a :class:`FrameSource` and the workcell camera.

    :meth:`poll` takes one frame (tests, or a caller's own thread); :meth:`start` polls on a
    background thread; :meth:`latest` never blocks. Depths outside the camera's ``range_m`` become
    "no return", as in the simulated camera.

    Args:
        camera: the workcell camera (pose T_world_camera, intrinsics, resolution, range).
        frames: where frames come from.
    """

    def __init__(self, camera: CameraConfig, frames: FrameSource) -> None:
        self.camera = camera
        self.frames = frames
        self.error: BaseException | None = None
        """The exception that stopped the background thread, if any."""
        self._latest: PointCloud | None = None
        self._latest_depth: DepthFrame | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def poll(self, timeout_s: float = 0.1) -> PointCloud | None:
        """Take one frame, unproject it and keep it as the latest; None if no frame came in time.

        Raises:
            CameraError: the image does not have the camera's resolution.
        """
        frame = self.frames.wait_frame(timeout_s)
        if frame is None:
            return None
        d = np.array(frame.depth, np.float32)
        lo, hi = self.camera.range_m
        d[(d < lo) | (d > hi)] = 0.0  # NaN stays NaN: the controller flags it
        try:
            pts = depth_to_points(d, self.camera)
        except ToolawareError as e:
            raise CameraError(str(e)) from None
        cloud = PointCloud(pts, frame.stamp, self.camera.name)
        with self._lock:
            self._latest, self._latest_depth = cloud, DepthFrame(d, frame.stamp)
        return cloud

    def latest(self) -> PointCloud | None:
        """The newest cloud (world frame) or None."""
        with self._lock:
            return self._latest

    def latest_depth(self) -> DepthFrame | None:
        """The newest depth image [m] after range clipping (the controller also accepts depth)."""
        with self._lock:
            return self._latest_depth

    def start(self) -> RealSenseDepthSource:
        """Poll on a background thread (``toolaware-realsense``) until :meth:`stop`."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="toolaware-realsense", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self.poll(0.5)
        except BaseException as e:  # surfaced through .error; latest() goes stale, the loop holds
            self.error = e

    def stop(self) -> None:
        """Stop the thread and release the camera."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.frames.close()


def open_realsense(workcell: Workcell, camera: str | None = None, *, serial: str | None = None,
                   clock: Callable[[], float] = time.monotonic) -> RealSenseDepthSource:  # fmt: skip
    """A started RealSense source for the workcell camera named ``camera`` (default: the first)."""
    cam = find_camera(workcell, camera)
    return RealSenseDepthSource(cam, RealSensePipeline(cam, serial=serial, clock=clock)).start()


def find_camera(workcell: Workcell, name: str | None) -> CameraConfig:
    """The workcell camera called ``name`` (None: the first)."""
    if name is None:
        return workcell.cameras[0]
    for c in workcell.cameras:
        if c.name == name:
            return c
    raise CameraError(f"camera: got {name!r}; allowed: {[c.name for c in workcell.cameras]}")
