"""Scripted obstacle motion for the simulation: static, straight line at a speed, waypoints."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from toolaware_core.control.inputs import ObstacleState
from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.workcell.schema import SceneObstacle, ShapeName

MotionKind = Literal["static", "line", "waypoints"]


@dataclass(frozen=True)
class ScriptedObstacle:
    """An obstacle and how its centre moves (world frame; orientation fixed).

    ``static``: stays at ``start``. ``line``: ``start + velocity * (t - t0)`` for ``t >= t0``
    (``start`` before), stopping after ``duration`` seconds if given. ``waypoints``: from ``start``
    through ``waypoints`` at ``speed``, then stays at the last one.
    """

    shape: ShapeName
    """``box`` or ``cylinder``."""
    size: tuple[float, float, float]
    """Edge lengths, or (diameter, diameter, height) [m]."""
    start: tuple[float, float, float]
    """Centre at t = 0, world frame [m]."""
    motion: MotionKind = "static"
    """How it moves."""
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """``line``: velocity of the centre, world frame [m/s]."""
    waypoints: tuple[tuple[float, float, float], ...] = field(default_factory=tuple)
    """``waypoints``: centres to visit after ``start`` [m]."""
    speed: float = 0.0
    """``waypoints``: travel speed [m/s]."""
    t0: float = 0.0
    """Time the motion starts [s]."""
    duration: float | None = None
    """``line``: stop after this long [s]; None moves forever."""
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Fixed orientation [rad]."""

    def __post_init__(self) -> None:
        if self.motion not in ("static", "line", "waypoints"):
            raise ToolawareError(
                f"obstacle motion: got {self.motion!r}; allowed: 'static', 'line', 'waypoints'"
            )
        if self.motion == "waypoints" and (not self.waypoints or self.speed <= 0):
            raise ToolawareError("obstacle waypoints: need at least one waypoint and speed > 0 m/s")

    def position(self, t: float) -> np.ndarray:
        """Centre (3,) at time t [s], world frame [m]."""
        p0 = np.asarray(self.start, float)
        tau = max(t - self.t0, 0.0)
        if self.motion == "static" or tau == 0.0:
            return p0
        if self.motion == "line":
            if self.duration is not None:
                tau = min(tau, self.duration)
            return p0 + np.asarray(self.velocity, float) * tau
        pts = np.vstack([p0, np.asarray(self.waypoints, float)])
        s = tau * self.speed
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            L = float(np.linalg.norm(b - a))
            if s <= L:
                return a + (b - a) * (s / L if L > 0 else 0.0)
            s -= L
        return pts[-1]

    def velocity_at(self, t: float, h: float = 1e-4) -> np.ndarray:
        """Centre velocity (3,) at time t [m/s] (finite difference of :meth:`position`)."""
        return (self.position(t + h) - self.position(max(t - h, 0.0))) / (t + h - max(t - h, 0.0))

    def state(self, t: float) -> ObstacleState:
        """Ground-truth state at time t."""
        T = make_transform(self.position(t), self.rpy)
        v = self.velocity_at(t)
        return ObstacleState(self.shape, T, self.size, (float(v[0]), float(v[1]), float(v[2])))

    @staticmethod
    def from_scene_obstacle(ob: SceneObstacle) -> ScriptedObstacle:
        """A user-placed obstacle of the workcell (constant velocity)."""
        moving = any(abs(v) > 0 for v in ob.velocity)
        return ScriptedObstacle(
            shape=ob.shape,
            size=ob.size,
            start=ob.pose.xyz,
            motion="line" if moving else "static",
            velocity=ob.velocity,
            rpy=ob.pose.rpy,
        )
