"""Runtime kinematics for the controller: pinocchio when installed, else the numpy KinematicChain.

Both give the flange pose, its linear Jacobian and the iterative IK refinement with the same
tolerances, so the controller runs unchanged on the GPU box (torch and numpy only).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from toolaware_core.robot.chain import KinematicChain
from toolaware_core.robot.roll_unwind import unwind_roll_np

try:  # the runtime IK of the foundation needs pinocchio
    from toolaware_core.control.ik import IKResult, solve_ik
except ImportError:  # pragma: no cover - exercised on the GPU box only
    IKResult = None  # type: ignore[assignment,misc]
    solve_ik = None  # type: ignore[assignment]


class RuntimeKinematics(Protocol):
    """What the controller needs from a kinematics library."""

    chain: KinematicChain
    """The pinocchio-free description (limits, home)."""

    def fk(self, q: np.ndarray) -> np.ndarray:
        """T_base_ee (4, 4) at q (nq,) [rad]."""
        ...

    def jac_lin(self, q: np.ndarray) -> np.ndarray:
        """(3, nq) linear flange Jacobian, base axes [m/rad]."""
        ...

    def ik(self, T_base_target: np.ndarray, q_seed: np.ndarray) -> tuple[np.ndarray, bool, float]:
        """Refined joints (nq,), success flag and remaining position error [m]."""
        ...


class PinocchioKinematics:
    """Runtime kinematics on a :class:`~toolaware_core.robot.model.RobotModel` (pinocchio)."""

    def __init__(
        self, robot: object, pos_tol: float = 1e-6, rot_tol: float = 1e-5, max_iters: int = 50
    ) -> None:
        import pinocchio as pin

        self._pin = pin
        self.robot = robot
        self.chain: KinematicChain = robot.chain  # type: ignore[attr-defined]
        self.pos_tol, self.rot_tol, self.max_iters = pos_tol, rot_tol, max_iters

    def fk(self, q: np.ndarray) -> np.ndarray:
        """T_base_ee (4, 4)."""
        return self.robot.fk(q)  # type: ignore[attr-defined,no-any-return]

    def jac_lin(self, q: np.ndarray) -> np.ndarray:
        """(3, nq) linear Jacobian (LOCAL_WORLD_ALIGNED)."""
        r = self.robot
        pin = self._pin
        J = pin.computeFrameJacobian(r.model, r.data, q, r.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)  # type: ignore[attr-defined]
        return np.asarray(J[:3])

    def ik(self, T_base_target: np.ndarray, q_seed: np.ndarray) -> tuple[np.ndarray, bool, float]:
        """Damped Gauss-Newton (:func:`toolaware_core.control.ik.solve_ik`)."""
        assert solve_ik is not None
        res = solve_ik(
            self.robot,  # type: ignore[arg-type]
            T_base_target,
            q_seed,
            pos_tol=self.pos_tol,
            rot_tol=self.rot_tol,
            max_iters=self.max_iters,
        )
        return res.q, res.success, res.pos_err


def _log3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (3, 3) [rad]."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    th = float(np.arccos(c))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-7:
        return 0.5 * w
    if np.pi - th < 1e-4:  # near pi: axis from the symmetric part
        B = (R + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / np.sqrt(max(B[k, k], 1e-12))
        if axis @ w < 0:
            axis = -axis
        return axis * th
    return w * (th / (2.0 * np.sin(th)))


class ChainKinematics:
    """Runtime kinematics on a :class:`KinematicChain` in numpy (no pinocchio)."""

    def __init__(
        self, chain: KinematicChain, pos_tol: float = 1e-6, rot_tol: float = 1e-5, max_iters: int = 50
    ) -> None:
        self.chain = chain
        self.pos_tol, self.rot_tol, self.max_iters = pos_tol, rot_tol, max_iters
        self._j_ee = chain.link_joint[chain.ee_frame]
        self._T_j_ee = chain.T_joint_link[chain.ee_frame]

    def _fk_all(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Tj = self.chain.joint_transforms(q)
        T = (np.eye(4) if self._j_ee < 0 else Tj[self._j_ee]) @ self._T_j_ee
        return Tj, T

    def _jac(self, Tj: np.ndarray, T: np.ndarray) -> np.ndarray:
        """(6, nq) geometric Jacobian, base axes (linear rows first); serial chain."""
        z = np.einsum("jab,jb->ja", Tj[:, :3, :3], self.chain.axes)
        lin = np.cross(z, T[:3, 3] - Tj[:, :3, 3])
        return np.concatenate([lin.T, z.T], axis=0)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """T_base_ee (4, 4)."""
        return self._fk_all(np.asarray(q, float))[1]

    def jac_lin(self, q: np.ndarray) -> np.ndarray:
        """(3, nq) linear Jacobian."""
        Tj, T = self._fk_all(np.asarray(q, float))
        return self._jac(Tj, T)[:3]

    def ik(self, T_base_target: np.ndarray, q_seed: np.ndarray) -> tuple[np.ndarray, bool, float]:
        """Levenberg-Marquardt on the world-aligned pose error, as ``solve_ik``."""
        q = np.asarray(q_seed, float).copy()
        lo, hi = self.chain.q_lower, self.chain.q_upper
        pe = float("inf")
        for it in range(self.max_iters + 1):
            Tj, T = self._fk_all(q)
            e = np.concatenate([T_base_target[:3, 3] - T[:3, 3], _log3(T_base_target[:3, :3] @ T[:3, :3].T)])
            pe, re = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
            if pe < self.pos_tol and re < self.rot_tol:
                return q, True, pe
            if it == self.max_iters:
                break
            J = self._jac(Tj, T)
            # the flange roll the long way round when the short way would pass the last joint's limit
            e[3:] = unwind_roll_np(e[3:], J[3:, -1], q[-1], lo[-1], hi[-1])
            lam = 1e-10 + 1e-3 * float(e @ e)
            dq = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(6), e)
            step = float(np.abs(dq).max())
            if step > 0.3:
                dq *= 0.3 / step
            q = np.clip(q + dq, lo, hi)
        return q, False, pe


def runtime_kinematics(robot: object) -> RuntimeKinematics:
    """Pinocchio kinematics for a RobotModel, numpy kinematics for a KinematicChain."""
    if isinstance(robot, KinematicChain):
        return ChainKinematics(robot)
    return PinocchioKinematics(robot)
