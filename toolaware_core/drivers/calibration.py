"""Camera extrinsics from a marker on the flange seen at known joint configurations.

Put a marker (a sphere, an ArUco centre) at ``p_flange_marker`` in the flange frame, move the arm
to K >= 3 configurations ``q_k`` that spread the flange in 3D, and measure the marker in the camera
optical frame each time (``p_camera_k``, from the depth image). Forward kinematics gives the same
points in the world frame, ``p_world_k = T_world_base T_base_flange(q_k) p_flange_marker``, and the
camera pose is the rigid transform that best maps one set onto the other (Kabsch / Umeyama without
scale): with centred points ``P`` (camera) and ``Q`` (world) and ``H = P^T Q = U S V^T``,

    R = V diag(1, 1, det(V U^T)) U^T,   t = mean(Q) - R mean(P),   T_world_camera = [R t; 0 1].

The residual (RMS and max of ``|R p_camera_k + t - p_world_k|``) says how well the measurements agree.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.transforms import matrix_to_rpy
from toolaware_core.robot.chain import load_chain
from toolaware_core.workcell.schema import Pose, Workcell


class CalibrationError(ToolawareError):
    """The calibration data cannot determine a camera pose."""


@dataclass(frozen=True)
class CalibrationResult:
    """An estimated camera pose and how well it fits."""

    camera: str
    """Workcell camera name."""
    T_world_camera: np.ndarray
    """(4, 4) pose of the optical frame in the world."""
    rms_m: float
    """Root-mean-square residual [m]."""
    max_m: float
    """Largest residual [m]."""
    residuals_m: np.ndarray
    """(K,) residual of each point [m]."""

    def summary(self) -> dict[str, object]:
        """JSON-ready: camera, xyz [m], rpy [rad], rms_m, max_m, points."""
        return {
            "camera": self.camera,
            "xyz": self.T_world_camera[:3, 3].tolist(),
            "rpy": matrix_to_rpy(self.T_world_camera[:3, :3]).tolist(),
            "rms_m": self.rms_m,
            "max_m": self.max_m,
            "points": int(self.residuals_m.size),
        }


def rigid_transform(p_src: np.ndarray, p_dst: np.ndarray) -> np.ndarray:
    """Least-squares rigid transform T_dst_src (4, 4) with ``p_dst ~ R p_src + t`` (Kabsch).

    Args:
        p_src, p_dst: (K, 3) corresponding points [m], K >= 3, not all on one line.

    Raises:
        CalibrationError: shapes differ, K < 3, non-finite values, or the points are (nearly) collinear.
    """
    P, Q = np.asarray(p_src, float), np.asarray(p_dst, float)
    if P.shape != Q.shape or P.ndim != 2 or P.shape[1] != 3:
        raise CalibrationError(f"points: got shapes {P.shape} and {Q.shape}; allowed: two (K, 3) arrays")
    if P.shape[0] < 3:
        raise CalibrationError(f"points: got {P.shape[0]}; allowed: at least 3 correspondences")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(Q))):
        raise CalibrationError("points: NaN or inf values; allowed: finite coordinates [m]")
    mp, mq = P.mean(0), Q.mean(0)
    Pc, Qc = P - mp, Q - mq
    for name, X in (("camera", Pc), ("world", Qc)):
        s = np.linalg.svd(X, compute_uv=False)
        if s[1] < 1e-3 * max(s[0], 1e-12) or s[0] < 1e-6:
            raise CalibrationError(
                f"{name} points are (nearly) collinear (singular values {np.round(s, 6).tolist()});"
                " allowed: configurations that spread the marker over a plane or a volume"
            )
    U, _, Vt = np.linalg.svd(Pc.T @ Qc)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, mq - R @ mp
    return T


def marker_points_world(workcell: Workcell, qs: np.ndarray, p_flange_marker: Sequence[float]) -> np.ndarray:
    """World positions (K, 3) [m] of a flange marker at joint configurations ``qs`` (K, nq) [rad]."""
    chain = load_chain(workcell)
    qs = np.atleast_2d(np.asarray(qs, float))
    if qs.shape[1] != chain.nq:
        raise CalibrationError(f"joint configurations: got shape {qs.shape}; allowed: (K, {chain.nq}) [rad]")
    p = np.append(np.asarray(p_flange_marker, float), 1.0)
    if p.shape != (4,):
        raise CalibrationError(f"p_flange_marker: got {p_flange_marker!r}; allowed: 3 coordinates [m]")
    return np.stack([(chain.T_world_base @ chain.link_pose(q, chain.ee_frame) @ p)[:3] for q in qs])


def calibrate_camera(
    workcell: Workcell,
    qs: np.ndarray,
    p_camera_marker: np.ndarray,
    p_flange_marker: Sequence[float] = (0.0, 0.0, 0.0),
    *,
    camera: str | None = None,
) -> CalibrationResult:
    """Estimate T_world_camera of a workcell camera from flange-marker observations.

    Args:
        workcell: the cell (robot, its base pose T_world_base, the cameras).
        qs: (K, nq) joint configurations [rad].
        p_camera_marker: (K, 3) the marker measured in the camera optical frame [m].
        p_flange_marker: the marker in the flange frame [m].
        camera: workcell camera name (default: the first).
    """
    cam = _camera_name(workcell, camera)
    p_world = marker_points_world(workcell, qs, p_flange_marker)
    T = rigid_transform(p_camera_marker, p_world)
    P = np.asarray(p_camera_marker, float)
    res = np.linalg.norm(P @ T[:3, :3].T + T[:3, 3] - p_world, axis=1)
    return CalibrationResult(cam, T, float(np.sqrt(np.mean(res**2))), float(res.max()), res)


def apply_calibration(workcell: Workcell, result: CalibrationResult) -> Workcell:
    """A copy of the workcell with the camera's pose replaced by ``result.T_world_camera``."""
    T = result.T_world_camera
    pose = Pose(tuple(float(x) for x in T[:3, 3]), tuple(float(x) for x in matrix_to_rpy(T[:3, :3])))  # type: ignore[arg-type]
    cams = tuple(
        dataclasses.replace(c, pose=pose) if c.name == result.camera else c for c in workcell.cameras
    )
    return dataclasses.replace(workcell, cameras=cams)


def _camera_name(workcell: Workcell, camera: str | None) -> str:
    names = [c.name for c in workcell.cameras]
    if camera is None:
        return names[0]
    if camera not in names:
        raise CalibrationError(f"camera: got {camera!r}; allowed: {names}")
    return camera
