"""RobotDriver and DepthSource over a :class:`~toolaware_core.sim.world.SimWorld`."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from toolaware_core.drivers.base import JointState, PointCloud

if TYPE_CHECKING:
    from toolaware_core.sim.world import SimWorld


class SimRobotDriver:
    """The simulated arm: targets go to the MuJoCo position servos (applied at the next physics step)."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.target = world.q

    def read_state(self) -> JointState:
        """Joint state of the simulation now (stamp = simulation time)."""
        return JointState(self.world.q, self.world.dq, self.world.t)

    def send_target(self, q_des: np.ndarray) -> None:
        """Set the servo targets (nq,) [rad]."""
        q_des = np.asarray(q_des, float)
        if q_des.shape != self.target.shape or not np.all(np.isfinite(q_des)):
            raise ValueError(
                f"send_target: got {q_des!r}; allowed: {self.target.shape} finite joint angles [rad]"
            )
        self.target = q_des.copy()
        self.world.data.ctrl[:] = self.target

    def hold(self) -> None:
        """Target = measured position."""
        self.send_target(self.world.q)


class SimDepthSource:
    """The simulated camera: :meth:`capture` renders a frame, :meth:`latest` returns the newest one."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self._latest: PointCloud | None = None
        self.last_depth: np.ndarray | None = None
        self.last_ms = 0.0

    def capture(self) -> PointCloud:
        """Render the current state (stamp = simulation time) and keep it as the latest."""
        depth, pts, ms = self.world.render()
        self.last_depth, self.last_ms = depth, ms
        self._latest = PointCloud(pts, self.world.t, self.world.camera.cam.name)
        return self._latest

    def latest(self) -> PointCloud | None:
        """The newest rendered cloud."""
        return self._latest
