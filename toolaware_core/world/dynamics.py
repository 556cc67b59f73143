"""The joint servo model of the training world (gravity-free position servo, 50 Hz)."""

from __future__ import annotations

import torch

from toolaware_core.world.config import ServoConfig


class JointServo:
    """Batched joint position servo with speed and acceleration limits (see :class:`ServoConfig`).

    Args:
        q_lower, q_upper: (nq,) position limits [rad].
        dq_max: (nq,) speed limits [rad/s].
        dt: control period [s].
        cfg: servo constants.
    """

    def __init__(
        self,
        q_lower: torch.Tensor,
        q_upper: torch.Tensor,
        dq_max: torch.Tensor,
        dt: float,
        cfg: ServoConfig | None = None,
    ) -> None:
        self.cfg = cfg or ServoConfig()
        self.q_lower, self.q_upper, self.dq_max = q_lower, q_upper, dq_max
        self.a_max = dq_max / self.cfg.accel_time_s
        """(nq,) acceleration limits [rad/s^2]."""
        self.dt = dt

    def step(
        self, q: torch.Tensor, dq: torch.Tensor, q_des: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One tick: (q, dq) (N, nq) [rad, rad/s] toward q_des (N, nq) [rad] -> new (q, dq)."""
        dt = self.dt
        q_des = torch.minimum(torch.maximum(q_des, self.q_lower), self.q_upper)
        e = q_des - q
        ae = e.abs()
        adt = self.a_max * dt
        # braking from v covers at most dt^2 a (k (k + 1) / 2 + 1/8) with k = v / (a dt): keep it <= |e|
        e_b = (ae - adt * dt / 8).clamp(min=0)
        v_brake = adt * (torch.sqrt(0.25 + 2.0 * e_b / (adt * dt)) - 0.5)
        # within one velocity increment of the target it may arrive in one tick (stopping takes one more)
        v_brake = torch.maximum(v_brake, adt)
        v_star = torch.minimum(torch.minimum(ae / dt, v_brake), self.dq_max)
        v_star = torch.sign(e) * v_star
        dv = torch.maximum(torch.minimum(v_star - dq, self.a_max * dt), -self.a_max * dt)
        dq_new = dq + dv
        q_new = q + dq_new * dt
        at_limit = (q_new < self.q_lower) | (q_new > self.q_upper)
        q_new = torch.minimum(torch.maximum(q_new, self.q_lower), self.q_upper)
        dq_new = torch.where(at_limit, torch.zeros_like(dq_new), dq_new)
        return q_new, dq_new
