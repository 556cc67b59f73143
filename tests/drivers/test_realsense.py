"""RealSenseDepthSource turns synthetic depth frames into world points through the workcell camera."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from toolaware_core.drivers import DepthSource
from toolaware_core.drivers.errors import CameraError, DriverNotInstalled
from toolaware_core.drivers.realsense import (
    ArrayFrameSource,
    RealSenseDepthSource,
    RealSensePipeline,
    find_camera,
)
from toolaware_core.drivers.recorded import RecordedCloudSource
from toolaware_core.drivers.synthetic import render_box_depth, write_recorded_cloud
from toolaware_core.workcell import Workcell


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_plane_lands_where_it_is(tiny_workcell: Workcell) -> None:
    cam = tiny_workcell.cameras[0]
    lo, hi = np.array([-2.0, -2.0, -0.1]), np.array([2.0, 2.0, 0.0])  # a floor whose top is z = 0
    depth = render_box_depth(cam, [(lo, hi)])
    assert (depth > 0).mean() > 0.3
    clock = Clock()
    src = RealSenseDepthSource(cam, ArrayFrameSource([depth], clock=clock))
    assert isinstance(src, DepthSource) and src.latest() is None
    cloud = src.poll()
    assert cloud is not None and cloud is src.latest()
    assert cloud.stamp == 100.0 and cloud.camera == cam.name
    assert cloud.points.dtype == np.float32 and cloud.points.shape == (int((depth > 0).sum()), 3)
    np.testing.assert_allclose(cloud.points[:, 2], 0.0, atol=1e-4)  # world frame: on the floor


def test_range_clipping_and_nan(tiny_workcell: Workcell) -> None:
    cam = dataclasses.replace(tiny_workcell.cameras[0], range_m=(0.5, 2.0))
    w, h = cam.resolution
    depth = np.full((h, w), 1.0, np.float32)
    depth[0, :5] = 0.2  # too near
    depth[1, :5] = 5.0  # too far
    depth[2, 0] = np.nan  # invalid: kept, as NaN, for the controller to flag
    src = RealSenseDepthSource(cam, ArrayFrameSource([depth]))
    cloud = src.poll()
    assert cloud is not None and cloud.points.shape[0] == w * h - 10
    assert np.isnan(cloud.points).any(axis=1).sum() == 1
    d = src.latest_depth()
    assert d is not None and (d.depth[:2, :5] == 0).all()


def test_wrong_resolution(tiny_workcell: Workcell) -> None:
    src = RealSenseDepthSource(tiny_workcell.cameras[0], ArrayFrameSource([np.ones((10, 10))]))
    with pytest.raises(CameraError, match="depth shape"):
        src.poll()


def test_background_thread(tiny_workcell: Workcell) -> None:
    cam = tiny_workcell.cameras[0]
    w, h = cam.resolution
    src = RealSenseDepthSource(cam, ArrayFrameSource([np.ones((h, w), np.float32)])).start()
    import time

    for _ in range(200):
        if src.latest() is not None:
            break
        time.sleep(0.01)
    src.stop()
    assert src.latest() is not None and src.error is None


def test_without_pyrealsense2(tiny_workcell: Workcell, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(DriverNotInstalled, match=r"toolaware\[realsense\]"):
        RealSensePipeline(tiny_workcell.cameras[0])


def test_find_camera(tiny_workcell: Workcell) -> None:
    with pytest.raises(CameraError, match="allowed"):
        find_camera(tiny_workcell, "nope")


def test_recorded_cloud_replays_fresh(tiny_workcell: Workcell, tmp_path) -> None:
    path = write_recorded_cloud(tiny_workcell, tmp_path / "cloud.npz", frames=2)
    clock = Clock()
    src = RecordedCloudSource(path, rate_hz=25.0, clock=clock)
    a = src.latest()
    assert a.stamp == 100.0 and a.points.shape[1] == 3 and a.points.shape[0] > 0
    clock.t += 0.05  # one period and a bit later: the next frame, stamped on arrival
    b = src.latest()
    assert b.stamp == pytest.approx(100.04) and clock.t - b.stamp < 0.04 + 1e-9
    with pytest.raises(CameraError, match="does not exist"):
        RecordedCloudSource(tmp_path / "missing.npz")
    np.savez(tmp_path / "bad.npz", points=np.zeros((4, 2)))
    with pytest.raises(CameraError, match="points shape"):
        RecordedCloudSource(tmp_path / "bad.npz")
