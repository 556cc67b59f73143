"""Inverse kinematics: the nominal differential IK and the iterative IK refinement.

Both work in the robot base frame with pinocchio. Errors are taken in the local frame of the
flange: ``err = log6(T_base_ee^-1 T_base_target)``, so a unit step of Gauss-Newton moves the flange
onto the target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from toolaware_core.errors import KinematicsError
from toolaware_core.robot.model import RobotModel
from toolaware_core.robot.roll_unwind import unwind_roll_np


@dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`solve_ik`."""

    q: np.ndarray
    """Joint configuration found (nq,) [rad], within the position limits."""
    success: bool
    """Whether both tolerances were met."""
    pos_err: float
    """Remaining position error [m]."""
    rot_err: float
    """Remaining rotation error [rad]."""
    iterations: int
    """Gauss-Newton iterations used."""


def pose_error(robot: RobotModel, q: np.ndarray, T_base_target: np.ndarray) -> tuple[np.ndarray, pin.SE3]:
    """6-vector local pose error [m, rad] (translation first) and the current flange pose."""
    pin.forwardKinematics(robot.model, robot.data, q)
    oMf = pin.updateFramePlacement(robot.model, robot.data, robot.ee_frame_id)
    return pin.log6(oMf.actInv(pin.SE3(T_base_target))).vector, oMf


def solve_ik(
    robot: RobotModel,
    T_base_target: np.ndarray,
    q_seed: np.ndarray,
    *,
    pos_tol: float = 1e-6,
    rot_tol: float = 1e-5,
    max_iters: int = 30,
    damping: float = 1e-10,
    max_step: float = 0.3,
) -> IKResult:
    """Iterative IK refinement (damped Gauss-Newton) from a nearby seed.

    Converges quadratically; from seeds within about 0.1 rad of a solution it typically meets
    1e-6 m and 1e-5 rad in 3 to 5 iterations.

    Args:
        robot: robot model (its pinocchio data is used as scratch).
        T_base_target: (4, 4) target flange pose in the base frame.
        q_seed: (nq,) initial guess [rad].
        pos_tol: position tolerance [m].
        rot_tol: rotation tolerance [rad].
        max_iters: iteration cap.
        damping: base Levenberg damping (squared) added to J J^T.
        max_step: largest joint change per iteration [rad].

    Raises:
        KinematicsError: a non-finite target or seed.
    """
    T_base_target = np.asarray(T_base_target, float)
    q = np.asarray(q_seed, float).copy()
    if not np.all(np.isfinite(T_base_target)) or not np.all(np.isfinite(q)):
        raise KinematicsError("IK input has NaN or infinity (target pose or seed)")
    model, data, fid = robot.model, robot.data, robot.ee_frame_id
    target = pin.SE3(T_base_target)
    eye6 = np.eye(6)
    for it in range(max_iters + 1):
        pin.forwardKinematics(model, data, q)
        oMf = pin.updateFramePlacement(model, data, fid)
        err = pin.log6(oMf.actInv(target)).vector
        pe, re = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        if pe < pos_tol and re < rot_tol:
            return IKResult(q, True, pe, re, it)
        if it == max_iters:
            break
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        # the flange roll the long way round when the short way would pass the last joint's limit
        w = unwind_roll_np(err[3:], J[3:, -1], q[-1], robot.q_lower[-1], robot.q_upper[-1])
        if np.array_equal(w, err[3:]):
            J = pin.Jlog6(oMf.actInv(target)) @ J
        else:  # unwound: a plain Gauss-Newton step on the long-way error (log6's Jacobian is the short way's)
            err = np.concatenate([err[:3], w])
        # Levenberg-Marquardt: damping grows with the error, so large errors take cautious steps
        # and the last steps are pure Gauss-Newton (quadratic convergence).
        lam = damping + 1e-3 * float(err @ err)
        dq = J.T @ np.linalg.solve(J @ J.T + lam * eye6, err)
        step = float(np.abs(dq).max())
        if step > max_step:
            dq *= max_step / step
        q = np.clip(q + dq, robot.q_lower, robot.q_upper)
    return IKResult(q, False, pe, re, max_iters)


@dataclass(frozen=True)
class DiffIKConfig:
    """Gains and limits of the nominal differential IK (one step per control tick)."""

    gain: float = 5.0
    """Proportional gain on the pose error [1/s]."""
    damping: float = 0.05
    """Damping of the least-squares solve [m] (lambda in J^T (J J^T + lambda^2 I)^-1)."""
    ee_speed: float = 0.5
    """Cap on the commanded end-effector linear speed [m/s]."""
    ee_ang_speed: float = 2.0
    """Cap on the commanded angular speed [rad/s]."""
    joint_speed_fraction: float = 0.8
    """Commanded joint speeds stay below this fraction of the limits."""
    limit_margin: float = 0.02
    """Joint position targets stay this far inside the limits [rad]."""


def diff_ik_step(
    robot: RobotModel,
    q: np.ndarray,
    T_base_target: np.ndarray,
    dt: float,
    cfg: DiffIKConfig | None = None,
) -> np.ndarray:
    """One tick of damped-least-squares differential IK; returns the joint target q_des (nq,) [rad].

    The twist toward the target is ``gain * err`` clipped to the EE speed caps (the flange roll unwound
    when the short way would pass the last joint's limit, :mod:`toolaware_core.robot.roll_unwind`); joint speeds are
    scaled uniformly to respect ``joint_speed_fraction`` of the limits; the target is clamped inside
    the position limits.
    """
    cfg = cfg or DiffIKConfig()
    err, oMf = pose_error(robot, q, T_base_target)
    J = pin.computeFrameJacobian(robot.model, robot.data, q, robot.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)
    # World-aligned twist: linear part of log6 in the local frame rotated to base axes.
    R = oMf.rotation
    # the flange roll the long way round when the short way would pass the last joint's limit
    w = unwind_roll_np(R @ err[3:], J[3:, -1], q[-1], robot.q_lower[-1], robot.q_upper[-1], cfg.limit_margin)
    v = np.concatenate([R @ err[:3], w]) * cfg.gain
    lin, ang = np.linalg.norm(v[:3]), np.linalg.norm(v[3:])
    if lin > cfg.ee_speed:
        v[:3] *= cfg.ee_speed / lin
    if ang > cfg.ee_ang_speed:
        v[3:] *= cfg.ee_ang_speed / ang
    dq = J.T @ np.linalg.solve(J @ J.T + cfg.damping**2 * np.eye(6), v)
    scale = np.max(np.abs(dq) / (cfg.joint_speed_fraction * robot.dq_max))
    if scale > 1.0:
        dq /= scale
    return np.clip(q + dq * dt, robot.q_lower + cfg.limit_margin, robot.q_upper - cfg.limit_margin)
