"""Joint-space MPPI after STORM (Bhardwaj et al. 2021), vectorized in torch on CPU or CUDA.

Controls are joint velocities u_t (nq,) held over each step dt; the state integrates
q_{t+1} = q_t + u_t dt. Per tick, with K samples over a horizon of T steps (0.5 s = 25 x 20 ms):

    eps_k      = smooth Gaussian noise (sigma per joint, linear interpolation between knots)
    u_k        = clip(u_mean + eps_k, +-joint_speed_fraction * dq_max)
    C_k        = sum_t gamma^t c(q_k,t, u_k,t) + terminal goal cost
    c          = w_pos |p_ee - p_target| + w_rot angle(R_ee, R_target)          (goal)
               + w_coll * sum_spheres relu(margin - d) / margin + w_hit * [d < 0] (collision)
               + w_lim * sum_j relu(|q_j - mid_j| - (half_range_j - margin))     (limits)
               + w_smooth * |u_t - u_{t-1}|^2 dt                                   (smoothness)
    w_k        = softmax(-(C_k - min C) / lambda)
    u_mean    <- (1 - alpha) u_mean + alpha * sum_k w_k u_k
    sigma_j   <- (1 - beta) sigma_j + beta * sqrt(sum_k w_k mean_t (u_k,t,j - u_mean_t,j)^2)
                 clipped to [sigma_min, sigma] * u_max   (STORM's covariance update: exploration
                 shrinks as the samples agree, e.g. near the goal, and grows back when they do not)
    q_des      = q + u_mean[0] dt;   warm start: u_mean shifted by one step for the next tick.

Two samples are always the current mean and "stop" (u = 0), as STORM's null samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from toolaware_core.baselines.field import ObstacleField, ToolSpec
from toolaware_core.baselines.robot_points import RobotSpheres
from toolaware_core.robot.chain import KinematicChain


@dataclass(frozen=True)
class MppiConfig:
    """Sampling, horizon and cost weights of the MPPI controller."""

    num_samples: int = 4000
    """Trajectories sampled per tick K (paper: 4,000)."""
    horizon_s: float = 0.5
    """Horizon [s] (paper: 0.5 s); steps T = horizon_s / dt."""
    num_knots: int = 4
    """Noise knots over the horizon (noise is linearly interpolated between them)."""
    sigma: float = 0.3
    """Noise standard deviation as a fraction of the commanded speed limit."""
    sigma_min: float = 0.03
    """Floor of the adapted noise std, as a fraction of the speed limit."""
    cov_step: float = 0.3
    """Step of the noise-std adaptation toward the weighted sample spread (0 keeps sigma fixed)."""
    temperature: float = 0.05
    """lambda of the softmax weights, relative to the cost spread of the batch."""
    step_size: float = 0.9
    """alpha of the mean update."""
    gamma: float = 0.98
    """Per-step discount of the running cost."""
    w_pos: float = 10.0
    """Position goal weight [1/m]."""
    w_rot: float = 1.0
    """Orientation goal weight [1/rad] (on the geodesic angle)."""
    w_terminal: float = 5.0
    """Extra weight of the goal cost at the last step."""
    w_coll: float = 40.0
    """Weight of the soft clearance cost."""
    w_hit: float = 1000.0
    """Cost of a sphere in contact (d < 0)."""
    margin: float = 0.05
    """Clearance below which the collision cost starts [m]."""
    w_lim: float = 100.0
    """Joint-limit weight [1/rad]."""
    limit_margin: float = 0.05
    """Distance from the position limits where the limit cost starts [rad]."""
    w_smooth: float = 0.05
    """Smoothness weight on |u_t - u_{t-1}|^2 dt."""
    joint_speed_fraction: float = 0.8
    """Sampled joint speeds are clipped to this fraction of the limits."""
    sphere_spacing: float = 1.5
    """Collision sphere spacing along capsules, in units of the radius."""
    seed: int = 0
    """Seed of the sampler."""


def quat_from_matrix(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4) (w, x, y, z) of rotation matrices (..., 3, 3), sign arbitrary.

    Shepperd's method: each row is computed from the largest of w, x, y, z, so rotations by
    about pi (a flange pointing down) are as accurate as any other.
    """
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    m01, m02, m10, m12, m20, m21 = (
        R[..., 0, 1],
        R[..., 0, 2],
        R[..., 1, 0],
        R[..., 1, 2],
        R[..., 2, 0],
        R[..., 2, 1],
    )
    cands = torch.stack(
        [
            torch.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], dim=-1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], dim=-1),
        ],
        dim=-2,
    )  # (..., 4 cases, 4): case k is 4 q_k * q
    diag = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1
    )
    k = diag.argmax(dim=-1, keepdim=True)
    q = torch.gather(cands, -2, k[..., None].expand(*k.shape[:-1], 1, 4)).squeeze(-2)
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)


def _to_device(a: np.ndarray, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """A host array on ``device`` without a stream synchronization (non-blocking copy)."""
    return torch.as_tensor(np.asarray(a, float), dtype=dtype).to(device, non_blocking=True)


class MppiController:
    """STORM-style joint-space MPPI.

    Args:
        chain: the robot's kinematic chain.
        field: obstacle perception (updated by the caller before :meth:`step`).
        dt: control period = rollout step [s].
        cfg: sampling and costs.
        tool: tool box (size, offset) in the flange frame, or None.
        device: ``cpu`` or ``cuda``.
    """

    def __init__(
        self,
        chain: KinematicChain,
        field: ObstacleField,
        dt: float,
        cfg: MppiConfig | None = None,
        tool: ToolSpec | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        self.cfg = cfg or MppiConfig()
        self.chain, self.field, self.dt = chain, field, dt
        self.device, self.dtype = torch.device(device), torch.float32
        self.T = max(1, round(self.cfg.horizon_s / dt))
        self.nq = chain.nq
        self.spheres = RobotSpheres(chain, tool, spacing=self.cfg.sphere_spacing, device=device)
        self.kin = self.spheres.kin
        self.ee_joint = chain.link_joint[chain.ee_frame]
        self.T_joint_ee = torch.as_tensor(
            chain.T_joint_link[chain.ee_frame], dtype=self.dtype, device=self.device
        )
        as_t = lambda a: torch.as_tensor(np.asarray(a, float), dtype=self.dtype, device=self.device)  # noqa: E731
        self.lo, self.hi = as_t(chain.q_lower), as_t(chain.q_upper)
        self.u_max = as_t(self.cfg.joint_speed_fraction * chain.dq_max)
        self.gen = torch.Generator(device=self.device).manual_seed(self.cfg.seed)
        self.u_mean = torch.zeros(self.T, self.nq, dtype=self.dtype, device=self.device)
        self.u_prev = torch.zeros(self.nq, dtype=self.dtype, device=self.device)
        self.sigma = self.cfg.sigma * self.u_max.clone()
        self._last_cost: torch.Tensor | None = None
        self._build_fk()
        self._build_groups()
        self.gather_spheres = self.device.type == "cuda"
        """Pose all spheres in one gather and query the field once (fewer, larger kernels: CUDA);
        False: one batch per joint group (no (K T, P, 3, 3) temporary: the CPU)."""

    def _build_fk(self) -> None:
        """Constants of :meth:`joint_frames`: Rodrigues' K and K^2 of every axis, parent offsets."""
        kin = self.kin
        a = kin.axes  # (nq, 3)
        z = torch.zeros_like(a[:, 0])
        K = torch.stack([z, -a[:, 2], a[:, 1], a[:, 2], z, -a[:, 0], -a[:, 1], a[:, 0], z], -1).view(-1, 3, 3)
        self._K, self._K2 = K, K @ K
        self._R_parent, self._p_parent = kin.T_parent_joint[:, :3, :3], kin.T_parent_joint[:, :3, 3]
        self._eye3 = torch.eye(3, dtype=self.dtype, device=self.device)

    def joint_frames(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """R_base_joint (N, nq, 3, 3) and p_base_joint (N, nq, 3) for q (N, nq) [rad].

        The same frames as :meth:`BatchedKinematics.joint_transforms` in about a fifth of the torch
        ops (they bound MPPI's speed on CUDA): R_j = R_parent_j (I + sin q_j K_j + (1 - cos q_j) K_j^2),
        composed down the chain.
        """
        s, c = torch.sin(q)[..., None, None], torch.cos(q)[..., None, None]
        R_loc = self._R_parent @ (self._eye3 + s * self._K + (1 - c) * self._K2)  # (N, nq, 3, 3)
        Rs: list[torch.Tensor] = []
        ps: list[torch.Tensor] = []
        for j, parent in enumerate(self.kin.parents):
            if parent < 0:
                Rs.append(R_loc[:, j])
                ps.append(self._p_parent[j].expand(q.shape[0], 3))
            else:
                Rs.append(Rs[parent] @ R_loc[:, j])
                ps.append(Rs[parent] @ self._p_parent[j] + ps[parent])
        return torch.stack(Rs, dim=1), torch.stack(ps, dim=1)

    @property
    def last_cost(self) -> float:
        """Softmax-weighted cost of the last tick's samples (NaN before the first; syncs on CUDA)."""
        return float("nan") if self._last_cost is None else float(self._last_cost)

    def _build_groups(self) -> None:
        joint = self.spheres.spheres.joint
        self._sphere_joint = torch.as_tensor(joint, dtype=torch.long, device=self.device)
        self.groups = [
            (int(j), torch.as_tensor(np.nonzero(joint == j)[0], device=self.device)) for j in np.unique(joint)
        ]

    def set_tool(self, tool: ToolSpec | None) -> None:
        """Change the tool box."""
        self.spheres.set_tool(tool)
        self._build_groups()

    def reset(self, q: np.ndarray) -> None:
        """New episode: zero mean (stand still) and zero previous command."""
        self.u_mean.zero_()
        self.u_prev.zero_()
        self.sigma = self.cfg.sigma * self.u_max.clone()

    def sample_noise(self, k: int) -> torch.Tensor:
        """Smooth noise (k, T, nq) [rad/s]: Gaussian knots linearly interpolated over the horizon."""
        c = self.cfg
        knots = torch.randn(k, c.num_knots, self.nq, generator=self.gen, dtype=self.dtype, device=self.device)
        knots = knots * self.sigma
        s = torch.linspace(0, c.num_knots - 1, self.T, dtype=self.dtype, device=self.device)
        i0 = s.floor().long().clamp(max=c.num_knots - 2) if c.num_knots > 1 else torch.zeros_like(s).long()
        if c.num_knots == 1:
            return knots.expand(k, self.T, self.nq).clone()
        f = (s - i0.to(self.dtype))[None, :, None]
        return knots[:, i0] * (1 - f) + knots[:, i0 + 1] * f

    def rollout(self, q0: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Joint trajectories (K, T, nq) from q0 (nq,) under controls u (K, T, nq): q_t+1 = q_t + u_t dt."""
        return q0 + torch.cumsum(u, dim=1) * self.dt

    def costs(self, q0: torch.Tensor, u: torch.Tensor, T_base_target: torch.Tensor) -> torch.Tensor:
        """Total cost (K,) of control sequences u (K, T, nq) from q0, toward the target flange pose."""
        c = self.cfg
        K, T, nq = u.shape
        qs = self.rollout(q0, u).reshape(K * T, nq)
        R, p = self.joint_frames(qs)  # (KT, nq, 3, 3), (KT, nq, 3)
        # goal
        R_j, p_j = R[:, self.ee_joint], p[:, self.ee_joint]
        T_je = self.T_joint_ee
        R_ee, p_ee = R_j @ T_je[:3, :3], R_j @ T_je[:3, 3] + p_j
        pos_err = torch.linalg.vector_norm(p_ee - T_base_target[:3, 3], dim=-1)
        q_ee = quat_from_matrix(R_ee)
        q_t = quat_from_matrix(T_base_target[:3, :3])
        rot_err = 2 * torch.arccos((q_ee @ q_t).abs().clamp(max=1 - 1e-7))
        goal = (c.w_pos * pos_err + c.w_rot * rot_err).reshape(K, T)
        # collision: clearance of every sphere, d = sdf(centre) - radius
        R_wb, p_wb = self.spheres.R_world_base, self.spheres.p_world_base
        if self.gather_spheres:
            d_all = self._sphere_clearance_gathered(R, p)
            soft = (torch.relu(c.margin - d_all) / c.margin).sum(dim=1)
            d_min = d_all.min(dim=1).values
        else:  # per joint group: no (KT, P, 3, 3) gather
            d_min = torch.full((K * T,), float("inf"), dtype=self.dtype, device=self.device)
            soft = torch.zeros(K * T, dtype=self.dtype, device=self.device)
            for j, idx in self.groups:
                pl = self.spheres.p_joint[idx]
                if j < 0:
                    p_base = pl.expand(K * T, -1, -1)
                else:
                    p_base = torch.einsum("nab,pb->npa", R[:, j], pl) + p[:, j, None]
                d = self.field.distance(p_base @ R_wb.T + p_wb) - self.spheres.radius[idx]
                soft = soft + (torch.relu(c.margin - d) / c.margin).sum(dim=1)
                d_min = torch.minimum(d_min, d.min(dim=1).values)
        coll = (c.w_coll * soft + c.w_hit * (d_min < 0).to(self.dtype)).reshape(K, T)
        # joint limits
        mid, half = (self.hi + self.lo) / 2, (self.hi - self.lo) / 2
        over = torch.relu((qs - mid).abs() - (half - c.limit_margin)).sum(dim=-1).reshape(K, T)
        lim = c.w_lim * over
        # smoothness
        du = torch.diff(u, dim=1, prepend=self.u_prev.expand(K, 1, nq))
        smooth = c.w_smooth * (du**2).sum(dim=-1) * self.dt
        disc = c.gamma ** torch.arange(T, dtype=self.dtype, device=self.device)
        running = ((goal + coll + lim + smooth) * disc).sum(dim=1)
        return running + c.w_terminal * goal[:, -1]

    def _sphere_clearance_gathered(self, R: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """Clearance (N, P) [m] of every sphere, posed by one gather and queried in one field call."""
        sj = self._sphere_joint  # (P,) joint of each sphere; base spheres (-1) read an identity frame
        n = R.shape[0]
        R_all = torch.cat([self._eye3.expand(n, 1, 3, 3), R], dim=1)[:, sj + 1]  # (N, P, 3, 3)
        p_all = torch.cat([torch.zeros_like(p[:, :1]), p], dim=1)[:, sj + 1]  # (N, P, 3)
        p_base = (R_all @ self.spheres.p_joint[:, :, None])[..., 0] + p_all
        p_world = p_base @ self.spheres.R_world_base.T + self.spheres.p_world_base
        return self.field.distance(p_world) - self.spheres.radius

    @torch.no_grad()
    def step(self, q: np.ndarray, T_base_target: np.ndarray) -> np.ndarray:
        """One control tick: joint position target q_des (nq,) [rad] within position and speed limits.

        On CUDA the whole tick stays on the device: q and the target go up once at the start, the
        field's tensors are copied once per perception update, and the command comes back at the
        end (the only synchronization).
        """
        c = self.cfg
        q0 = _to_device(q, self.dtype, self.device)
        Tt = _to_device(T_base_target, self.dtype, self.device)
        eps = self.sample_noise(c.num_samples)
        eps[0] = 0.0  # the current mean
        u = self.u_mean + eps
        u[1] = 0.0  # stop
        u = torch.maximum(torch.minimum(u, self.u_max), -self.u_max)
        cost = self.costs(q0, u, Tt)
        beta = cost.min()
        spread = (cost - beta).mean().clamp(min=1e-6)
        w = torch.softmax(-(cost - beta) / (c.temperature * spread), dim=0)
        self._last_cost = (w * cost).sum()  # stays on the device: read through last_cost
        new_mean = (w[:, None, None] * u).sum(dim=0)
        if c.cov_step > 0:
            u_spread = torch.sqrt((w[:, None, None] * (u - new_mean) ** 2).sum(dim=0).mean(dim=0))
            sig = (1 - c.cov_step) * self.sigma + c.cov_step * u_spread
            self.sigma = torch.maximum(torch.minimum(sig, c.sigma * self.u_max), c.sigma_min * self.u_max)
        self.u_mean = (1 - c.step_size) * self.u_mean + c.step_size * new_mean
        u0 = self.u_mean[0].clone()
        self.u_prev = u0
        self.u_mean = torch.cat([self.u_mean[1:], self.u_mean[-1:]], dim=0)  # warm start
        q_des = q0 + u0 * self.dt
        q_des = torch.maximum(torch.minimum(q_des, self.hi - 0.02), self.lo + 0.02)
        return q_des.cpu().double().numpy()


def _register() -> None:
    from toolaware_core.baselines.controller import register_baselines

    register_baselines("mppi")


_register()
