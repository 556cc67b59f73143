"""Joint position, joint speed and end-effector speed limits on a commanded step.

Every controller's output goes through :class:`StepLimiter`, so the limits hold whichever branch
produced the command. Within one control period dt the command may move each joint by at most
``joint_speed_fraction * dq_max * dt`` and the flange by at most ``ee_speed * dt`` (first order:
``|J_lin dq|``), and it stays ``margin`` inside the position limits.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StepLimiter:
    """Clamps a desired joint step to the speed and position limits."""

    q_lower: np.ndarray
    """(nq,) lower position limits [rad]."""
    q_upper: np.ndarray
    """(nq,) upper position limits [rad]."""
    dq_max: np.ndarray
    """(nq,) joint speed limits [rad/s] (already scaled by the allowed fraction)."""
    dt: float
    """Control period [s]."""
    ee_speed: float = float("inf")
    """End-effector linear speed limit [m/s]."""
    margin: float = 1e-3
    """Distance kept inside the position limits [rad]."""

    def __call__(
        self,
        q_ref: np.ndarray,
        q_goal: np.ndarray,
        jac_lin: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> np.ndarray:
        """The joint target closest to ``q_goal`` reachable from ``q_ref`` within one period.

        Args:
            q_ref: (nq,) where the command starts (the last command) [rad].
            q_goal: (nq,) where it wants to go [rad].
            jac_lin: optional q -> (3, nq) linear flange Jacobian [m/rad], for the EE speed limit.

        Returns:
            (nq,) target with ``|q - q_ref| <= dq_max dt`` per joint, the EE step within
            ``ee_speed dt`` (first order) and inside the position limits minus ``margin``.
        """
        lo, hi = self.q_lower + self.margin, self.q_upper - self.margin
        q_ref = np.clip(q_ref, lo, hi)
        step = np.clip(q_goal, lo, hi) - q_ref
        scale = 1.0
        cap = self.dq_max * self.dt
        ratio = float(np.max(np.abs(step) / cap))
        if ratio > 1.0:
            scale = 1.0 / ratio  # uniform scaling keeps the direction of the step
        if jac_lin is not None and np.isfinite(self.ee_speed):
            ee = float(np.linalg.norm(jac_lin(q_ref) @ (step * scale)))
            if ee > self.ee_speed * self.dt:
                scale *= self.ee_speed * self.dt / ee
        return np.clip(q_ref + step * scale, lo, hi)
