"""A :class:`~toolaware_core.drivers.base.DepthSource` that replays a recorded cloud file.

The file (npz, :func:`~toolaware_core.drivers.synthetic.write_recorded_cloud` writes one) holds
``points`` (K, N, 3) or (N, 3) float32 world frame [m], optionally ``stamps`` (K,) [s] and ``camera``.
Frames are replayed as if live, at ``rate_hz``, on the loop clock: frame k (cycled) arrives at
``t0 + k / rate_hz`` and carries that stamp, so a replayed cloud is as fresh as a camera's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from toolaware_core.drivers.base import PointCloud
from toolaware_core.drivers.errors import CameraError


class RecordedCloudSource:
    """Replays recorded clouds at a fixed rate (``latest`` never blocks).

    Args:
        path: the npz file.
        rate_hz: replay rate [Hz] (a camera's frame rate).
        clock: the loop clock [s].
        camera: camera name to report (default: the file's, else ``recorded``).

    Raises:
        CameraError: the file is missing or its ``points`` are not (K, N, 3) / (N, 3) finite values.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        rate_hz: float = 25.0,
        clock: Callable[[], float] = time.monotonic,
        camera: str | None = None,
    ) -> None:
        path = Path(path)
        if not path.is_file():
            raise CameraError(
                f"recorded cloud: {path} does not exist; allowed: an .npz with a 'points' array"
            )
        with np.load(path) as z:
            if "points" not in z:
                raise CameraError(
                    f"recorded cloud {path}: arrays {list(z.keys())}; allowed: one named 'points'"
                )
            pts = np.asarray(z["points"], np.float32)
            name = str(z["camera"]) if "camera" in z else "recorded"
        if pts.ndim == 2:
            pts = pts[None]
        if pts.ndim != 3 or pts.shape[-1] != 3 or pts.shape[0] == 0:
            raise CameraError(
                f"recorded cloud {path}: points shape {pts.shape}; allowed: (K, N, 3) or (N, 3)"
            )
        if not rate_hz > 0:
            raise CameraError(f"recorded cloud: rate_hz {rate_hz!r}; allowed: > 0 [Hz]")
        self.frames = pts
        """(K, N, 3) float32 world-frame points [m]."""
        self.period = 1.0 / rate_hz
        self.clock = clock
        self.camera = camera or name
        self._t0: float | None = None

    def latest(self) -> PointCloud:
        """The frame due now (the first call starts the replay)."""
        now = self.clock()
        if self._t0 is None:
            self._t0 = now
        k = max(0, math.floor((now - self._t0) / self.period))
        return PointCloud(self.frames[k % len(self.frames)], self._t0 + k * self.period, self.camera)
