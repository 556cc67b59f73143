"""Constant-velocity Kalman filter for obstacle centroids (one filter per tracked cluster).

State x = (p, v) in R^6 (world frame [m], [m/s]); measurement z = p (the centroid of a cluster).

    predict (dt):  x <- F x,          P <- F P F^T + Q,   F = [[I, dt I], [0, I]]
                   Q = q_acc * [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]]   (white acceleration)
    update (z):    S = H P H^T + R,   K = P H^T S^-1,   x <- x + K (z - H x),   P <- (I - K H) P
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class KalmanConfig:
    """Noise levels of the centroid filter."""

    q_acc: float = 4.0
    """Acceleration noise spectral density [m^2/s^3] (how quickly the velocity may change)."""
    r_pos: float = 0.02**2
    """Centroid measurement variance [m^2]."""
    p0_pos: float = 0.02**2
    """Initial position variance [m^2]."""
    p0_vel: float = 0.5**2
    """Initial velocity variance [m^2/s^2]."""


class CentroidKalman:
    """One track: x (6,), P (6, 6), the time of its state and of its last measurement."""

    def __init__(self, z: np.ndarray, stamp: float, cfg: KalmanConfig | None = None) -> None:
        self.cfg = cfg or KalmanConfig()
        self.x = np.concatenate([np.asarray(z, float), np.zeros(3)])
        self.P = np.diag([self.cfg.p0_pos] * 3 + [self.cfg.p0_vel] * 3)
        self.stamp = stamp
        self.last_seen = stamp
        self.H = np.hstack([np.eye(3), np.zeros((3, 3))])

    @property
    def position(self) -> np.ndarray:
        """Filtered centroid (3,) [m]."""
        return self.x[:3]

    @property
    def velocity(self) -> np.ndarray:
        """Filtered velocity (3,) [m/s]."""
        return self.x[3:]

    def predict(self, stamp: float) -> None:
        """Propagate to time ``stamp`` [s] (no-op for stamp <= current)."""
        dt = stamp - self.stamp
        if dt <= 0:
            return
        I3 = np.eye(3)
        F = np.block([[I3, dt * I3], [np.zeros((3, 3)), I3]])
        q = self.cfg.q_acc
        Q = q * np.block([[dt**4 / 4 * I3, dt**3 / 2 * I3], [dt**3 / 2 * I3, dt**2 * I3]])
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q
        self.stamp = stamp

    def update(self, z: np.ndarray, stamp: float) -> None:
        """Predict to ``stamp`` and fuse the measured centroid z (3,) [m]."""
        self.predict(stamp)
        H = self.H
        S = H @ self.P @ H.T + self.cfg.r_pos * np.eye(3)
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ (np.asarray(z, float) - H @ self.x)
        self.P = (np.eye(6) - K @ H) @ self.P
        self.last_seen = stamp
