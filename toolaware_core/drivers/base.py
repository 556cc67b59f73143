"""The two interfaces a real cell plugs in behind: a robot arm and a depth source.

A real arm driver (vendor SDK, ROS 2 bridge) implements :class:`RobotDriver`; a camera driver
(RealSense, ...) implements :class:`DepthSource`. The simulation implements both
(:mod:`toolaware_core.drivers.sim`). Times are seconds on one clock shared by both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class JointState:
    """Measured joint state."""

    q: np.ndarray
    """(nq,) joint positions [rad]."""
    dq: np.ndarray
    """(nq,) joint speeds [rad/s]."""
    stamp: float
    """Measurement time [s]."""


@dataclass(frozen=True)
class PointCloud:
    """One depth frame as points."""

    points: np.ndarray
    """(N, 3) float32 points, world frame [m]."""
    stamp: float
    """Capture time [s]."""
    camera: str
    """Name of the workcell camera that took it."""


@runtime_checkable
class RobotDriver(Protocol):
    """An arm under joint position control."""

    def read_state(self) -> JointState:
        """The latest measured joint state."""
        ...

    def send_target(self, q_des: np.ndarray) -> None:
        """Command joint position targets (nq,) [rad]; the driver keeps them until the next call."""
        ...

    def hold(self) -> None:
        """Stop where the arm stands now (target = measured position)."""
        ...


@runtime_checkable
class DepthSource(Protocol):
    """A depth camera (or several, merged) giving world-frame point clouds."""

    def latest(self) -> PointCloud | None:
        """The newest cloud, or None if none has arrived yet."""
        ...
