"""Constant-velocity Kalman filter against a hand-computed predict/update."""

from __future__ import annotations

import numpy as np

from toolaware_core.baselines.kalman import CentroidKalman, KalmanConfig


def test_one_predict_update_by_hand() -> None:
    cfg = KalmanConfig(q_acc=1.0, r_pos=0.01, p0_pos=0.04, p0_vel=1.0)
    kf = CentroidKalman(np.array([1.0, 0.0, 0.0]), 0.0, cfg)
    kf.update(np.array([1.1, 0.0, 0.0]), 0.1)
    # per axis (decoupled), dt = 0.1: P = F P0 F^T + Q
    dt = 0.1
    F = np.array([[1, dt], [0, 1]])
    P = F @ np.diag([0.04, 1.0]) @ F.T + np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    S = P[0, 0] + 0.01
    K = P[:, 0] / S
    x = np.array([1.0, 0.0]) + K * (1.1 - 1.0)
    np.testing.assert_allclose(kf.position[0], x[0], rtol=1e-12)
    np.testing.assert_allclose(kf.velocity[0], x[1], rtol=1e-12)
    P_post = P - np.outer(K, P[0])
    np.testing.assert_allclose(kf.P[np.ix_([0, 3], [0, 3])], P_post, rtol=1e-12)
    np.testing.assert_allclose(kf.position[1:], 0.0)


def test_tracks_constant_velocity() -> None:
    kf = CentroidKalman(np.zeros(3), 0.0)
    v = np.array([0.4, -0.2, 0.0])
    for k in range(1, 40):
        kf.update(v * k * 0.04, k * 0.04)
    np.testing.assert_allclose(kf.velocity, v, atol=1e-3)
    kf.predict(40 * 0.04)
    np.testing.assert_allclose(kf.position, v * 40 * 0.04, atol=1e-3)
