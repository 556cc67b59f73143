"""Artificial potential field controller (Khatib 1986), kinematic form for position-controlled arms.

One tick (rate ``1/dt``):

    v_att  = sat(k_att * (p_target - p_ee), v_max)  (+ the same for the orientation error)
    dq_att = J^T (J J^T + lambda^2 I)^-1 v_att        (damped least squares on the flange)
    U_rep  = sum_k 1/2 eta (1/d_k - 1/d0)^2  for d_k < d0   (d_k: clearance of robot sphere k)
    U_lim  = sum_j 1/2 k_lim (1/(q_j - lo_j) - 1/rho)^2 + (same for hi_j - q_j), within rho of a limit
    dq     = dq_att - k_rep * grad_q (U_rep + U_lim)     (grad_q U = sum_k J_k^T grad_x U: Khatib's
                                                          J^T F, taken by autograd through the FK)

Local minima: where the flange is pushed toward an obstacle (v_att . n < 0, n the unit repulsive
force on the wrist and tool spheres), the attractive velocity slides along the obstacle instead,
v_att <- v_att - w (v_att . n) n with w = clip((d0 - d_wrist) / (slide_band d0), 0, 1); head-on
(little tangential motion left) it is pushed along ``escape_dir`` projected onto the tangent plane
(boundary following), keeping the attractive speed. ``slide=False`` gives the plain Khatib field.
    q_des  = clip(q + s * dq * dt)   with s scaling dq to ``joint_speed_fraction`` of the speed limits.

The obstacle field is any :class:`toolaware_core.baselines.field.ObstacleField`. Pinocchio-free
(torch FK), so it runs wherever torch does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from toolaware_core.baselines.field import ObstacleField, ToolSpec
from toolaware_core.baselines.robot_points import RobotSpheres
from toolaware_core.robot.chain import KinematicChain
from toolaware_core.robot.fk_torch import BatchedKinematics


@dataclass(frozen=True)
class ApfConfig:
    """Gains and limits of the APF controller."""

    k_att: float = 4.0
    """Attractive gain on the position error [1/s]."""
    k_att_rot: float = 3.0
    """Attractive gain on the orientation error [1/s]."""
    v_max: float = 0.5
    """Cap on the attractive end-effector speed [m/s]."""
    w_max: float = 2.0
    """Cap on the attractive angular speed [rad/s]."""
    damping: float = 0.05
    """Damping lambda of the least-squares solve [m]."""
    eta: float = 0.0005
    """Repulsive gain eta [m^2 s^-1 (rad)] of U_rep = 1/2 eta (1/d - 1/d0)^2."""
    d0: float = 0.06
    """Influence distance of the repulsive potential [m]."""
    d_min: float = 0.005
    """Clearances are clamped to at least this [m] (keeps 1/d finite when in contact)."""
    k_rep: float = 1.0
    """Gain turning the potential gradient into a joint velocity [rad/s per unit gradient]."""
    k_lim: float = 0.002
    """Joint-limit potential gain."""
    rho: float = 0.15
    """Joint-limit influence distance [rad]."""
    joint_speed_fraction: float = 0.8
    """Commanded joint speeds stay below this fraction of the limits."""
    limit_margin: float = 0.02
    """Joint targets stay this far inside the position limits [rad]."""
    sphere_spacing: float = 1.0
    """Spacing of the robot's collision spheres, in units of the capsule radius."""
    slide: bool = True
    """Slide the attractive velocity along obstacles near the wrist (see the module docstring)."""
    slide_band: float = 0.5
    """Sliding is full once the wrist is this fraction of d0 inside the influence distance."""
    escape_dir: tuple[float, float, float] = (-1.0, 0.0, 0.0)
    """Preferred escape direction when head-on, base frame (projected onto the tangent plane)."""
    wrist_joints: int = 3
    """The last this many joint frames (and the tool) form the "wrist" whose force sets n."""


def _rotvec(R: torch.Tensor) -> torch.Tensor:
    """Rotation vector (3,) of a rotation matrix (3, 3) (axis * angle, angle in [0, pi])."""
    c = ((torch.trace(R) - 1) / 2).clamp(-1.0, 1.0)
    angle = torch.arccos(c)
    w = torch.stack([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = torch.sin(angle)
    if float(s) < 1e-6:
        if float(angle) < 1e-6:
            return w / 2
        # angle near pi: axis from the largest diagonal of (R + I) / 2
        B = (R + torch.eye(3, dtype=R.dtype)) / 2
        k = int(torch.argmax(torch.diagonal(B)))
        axis = B[:, k] / torch.sqrt(B[k, k].clamp(min=1e-12))
        return axis * angle
    return w * (angle / (2 * s))


class ApfController:
    """Khatib's APF on the robot's collision spheres, with a joint-limit potential.

    Args:
        chain: the robot's kinematic chain.
        field: obstacle perception (updated by the caller before :meth:`step`).
        dt: control period [s].
        cfg: gains.
        tool: tool box (size, offset) in the flange frame, or None.
    """

    def __init__(
        self,
        chain: KinematicChain,
        field: ObstacleField,
        dt: float,
        cfg: ApfConfig | None = None,
        tool: ToolSpec | None = None,
    ) -> None:
        self.cfg = cfg or ApfConfig()
        self.chain, self.field, self.dt = chain, field, dt
        self.dtype = torch.float64
        self.kin = BatchedKinematics(chain, dtype=self.dtype)
        self.spheres = RobotSpheres(chain, tool, spacing=self.cfg.sphere_spacing, dtype=self.dtype)
        self.lo = torch.as_tensor(chain.q_lower, dtype=self.dtype)
        self.hi = torch.as_tensor(chain.q_upper, dtype=self.dtype)
        self.last_potential = 0.0
        self.last_clearance = float("inf")
        self._force = np.zeros(3)
        self._wrist_d = float("inf")

    def set_tool(self, tool: ToolSpec | None) -> None:
        """Change the tool box."""
        self.spheres.set_tool(tool)

    def reset(self, q: np.ndarray) -> None:
        """New episode (the APF keeps no state besides diagnostics)."""
        self.last_potential = 0.0

    def potential(self, q: torch.Tensor, centres: torch.Tensor | None = None) -> torch.Tensor:
        """U_rep + U_lim (scalar) at one configuration q (nq,) [rad] (sphere centres (P, 3) if known)."""
        c = self.cfg
        if centres is None:
            centres = self.spheres.centres(q[None])[0]  # (P, 3)
        d = self.field.distance(centres) - self.spheres.radius
        d = d.clamp(min=c.d_min)
        rep = torch.where(d < c.d0, 0.5 * c.eta * (1 / d - 1 / c.d0) ** 2, torch.zeros_like(d)).sum()
        lim = torch.zeros((), dtype=q.dtype)
        for gap in (q - self.lo, self.hi - q):
            g = gap.clamp(min=1e-3)
            lim = (
                lim
                + torch.where(g < c.rho, 0.5 * c.k_lim * (1 / g - 1 / c.rho) ** 2, torch.zeros_like(g)).sum()
            )
        return rep + lim

    def potential_grad(self, q: np.ndarray) -> tuple[float, np.ndarray]:
        """U (float) and grad_q U (nq,) by autograd through the FK."""
        qt = torch.as_tensor(q, dtype=self.dtype).clone().requires_grad_(True)
        centres = self.spheres.centres(qt[None])[0]
        centres.retain_grad()
        U = self.potential(qt, centres)
        if not U.requires_grad:
            self._force, self._wrist_d = np.zeros(3), float("inf")
            return float(U), np.zeros(len(q))
        U.backward()
        grad = np.zeros(len(q)) if qt.grad is None else qt.grad.numpy().copy()
        # world-frame repulsive force on the wrist and tool spheres, for the sliding term
        wrist = torch.as_tensor(self.spheres.spheres.joint >= self.chain.nq - self.cfg.wrist_joints)
        wrist |= torch.as_tensor(self.spheres.spheres.is_tool)
        if centres.grad is not None and bool(wrist.any()):
            F_world = -centres.grad[wrist].sum(dim=0).numpy()
            self._force = self.chain.T_world_base[:3, :3].T @ F_world
            with torch.no_grad():
                dw = self.field.distance(centres[wrist]) - self.spheres.radius[wrist]
            self._wrist_d = float(dw.min())
        return float(U.detach()), grad

    def clearance(self, q: np.ndarray) -> float:
        """Smallest sphere clearance d_k [m] at q (diagnostics)."""
        with torch.no_grad():
            centres = self.spheres.centres(torch.as_tensor(q, dtype=self.dtype)[None])[0]
            return float((self.field.distance(centres) - self.spheres.radius).min())

    def attractive_velocity(self, q: np.ndarray, T_base_target: np.ndarray) -> np.ndarray:
        """dq_att (nq,) [rad/s]: DLS joint velocity toward the target flange pose (base frame)."""
        c = self.cfg
        with torch.no_grad():
            qt = torch.as_tensor(q, dtype=self.dtype)[None]
            T, J = self.kin.jacobian(qt)
            T, J = T[0], J[0]
            Tt = torch.as_tensor(T_base_target, dtype=self.dtype)
            v = c.k_att * (Tt[:3, 3] - T[:3, 3])
            w = c.k_att_rot * _rotvec(Tt[:3, :3] @ T[:3, :3].T)
            if float(torch.linalg.vector_norm(v)) > c.v_max:
                v = v * (c.v_max / torch.linalg.vector_norm(v))
            if c.slide:
                v = torch.as_tensor(self._slide(v.numpy()), dtype=self.dtype)
            if float(torch.linalg.vector_norm(w)) > c.w_max:
                w = w * (c.w_max / torch.linalg.vector_norm(w))
            twist = torch.cat([v, w])
            A = J @ J.T + c.damping**2 * torch.eye(6, dtype=self.dtype)
            return (J.T @ torch.linalg.solve(A, twist)).numpy()

    def _slide(self, v: np.ndarray) -> np.ndarray:
        """Attractive linear velocity (3,) with its push into the nearest wrist obstacle removed."""
        fn = float(np.linalg.norm(self._force))
        if fn < 1e-9 or not np.isfinite(self._wrist_d):
            return v
        n = self._force / fn
        w = float(np.clip((self.cfg.d0 - self._wrist_d) / (self.cfg.slide_band * self.cfg.d0), 0.0, 1.0))
        vn = float(v @ n)
        if vn >= 0 or w == 0.0:
            return v
        speed = float(np.linalg.norm(v))
        out = v - w * vn * n
        tangential = out - float(out @ n) * n
        if float(np.linalg.norm(tangential)) < 0.5 * speed:
            e = np.asarray(self.cfg.escape_dir, float)
            e_t = e - float(e @ n) * n
            if float(np.linalg.norm(e_t)) > 1e-6:
                out = out + w * speed * e_t / float(np.linalg.norm(e_t))
        norm = float(np.linalg.norm(out))
        return out * (speed / norm) if norm > 1e-9 else out  # redirected, not slowed

    def step(self, q: np.ndarray, T_base_target: np.ndarray) -> np.ndarray:
        """One control tick: joint position target q_des (nq,) [rad] within position and speed limits."""
        c = self.cfg
        q = np.asarray(q, float)
        U, grad = self.potential_grad(q)
        self.last_potential = U
        dq = self.attractive_velocity(q, T_base_target) - c.k_rep * grad
        cap = c.joint_speed_fraction * self.chain.dq_max
        scale = float(np.max(np.abs(dq) / cap))
        if scale > 1.0:
            dq = dq / scale
        return np.clip(
            q + dq * self.dt, self.chain.q_lower + c.limit_margin, self.chain.q_upper - c.limit_margin
        )


def _register() -> None:
    from toolaware_core.baselines.controller import register_baselines

    register_baselines("apf")


_register()
