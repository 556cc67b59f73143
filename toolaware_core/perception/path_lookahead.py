"""The critic's path look-ahead: where the nominal controller will take the arm, and how close it passes
the perceived obstacles on the way (``PerceptionConfig.critic_path``).

The critic predicts "a violation within the next 0.5 s under the nominal controller". Ranked against
that label on held-out episodes (docs/perception.md, "Sessions 21-22"), the true distance along the nominal
IK's own future path, with the obstacles moved along their velocities, scores AUROC 0.9999 (body) /
0.9971 (tool): the label is the path's clearance. Distances at the current pose alone cannot know where
the arm goes next. This module gives the critic that path, robot-only and from the proprio vector:

- :class:`NominalPath`: ``steps`` coarse steps of the nominal differential IK (the training world's gains
  and limits) from the current joints toward the target pose that the proprio vector holds, each step
  ``stride_ticks`` control ticks long (no servo lag). Every input is in the proprio vector, so the model
  computes it itself and no caller changes.
- :func:`path_clearances`: per path pose, the distance of the body capsules and of the tool box to the
  nearest qualifying cell of an occupancy grid (the model's SelfDistance at the path poses), clipped and
  scaled to [0, 1].

The model takes them for this tick's prediction and for its memory input (last tick's), so the critic
sees the obstacles' motion as their difference.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn

from toolaware_core.perception.features import JOINT_HISTORY
from toolaware_core.world.nominal_ik import NominalIKConfig, diff_ik_step_batched

if TYPE_CHECKING:
    from toolaware_core.perception.self_geometry import SelfDistance
    from toolaware_core.robot.chain import KinematicChain
    from toolaware_core.workcell import Workcell


def target_pose_from_proprio(proprio: torch.Tensor, nq: int) -> torch.Tensor:
    """(N, 4, 4) target flange pose (base frame) from the proprio vector's target position and 6D
    rotation (``features.build_proprio``'s layout), the rotation re-orthonormalized (Gram-Schmidt)."""
    i = JOINT_HISTORY * nq + 9
    p = proprio[:, i : i + 3]
    c0 = proprio[:, i + 3 : i + 6]
    c1 = proprio[:, i + 6 : i + 9]
    x = c0 / c0.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    y = c1 - (x * c1).sum(-1, keepdim=True) * x
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    z = torch.linalg.cross(x, y)
    n = proprio.shape[0]
    T = torch.zeros(n, 4, 4, dtype=proprio.dtype, device=proprio.device)
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, y, z, p
    T[:, 3, 3] = 1.0
    return T


class _GeometryJacobian:
    """Flange pose and geometric Jacobian (base frame, ``BatchedKinematics.jacobian``'s convention) from
    the self-distance's joint frames: one batched Rodrigues for every joint, fewer ops than the generic
    kinematics (which matters at batch 1)."""

    def __init__(self, geometry: SelfDistance, axes: torch.Tensor) -> None:
        self.geometry = geometry
        self.axes = axes

    def jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        g = self.geometry
        T_all = g.joint_frames(q)  # (N, nq + 1, 4, 4), index 0 the base
        T = T_all[:, g.flange_joint + 1] @ g.T_joint_flange
        z = (T_all[:, 1:, :3, :3] @ self.axes[:, :, None]).squeeze(-1)  # (N, nq, 3) joint axes
        lin = torch.linalg.cross(z, T[:, None, :3, 3] - T_all[:, 1:, :3, 3])
        return T, torch.cat([lin.transpose(1, 2), z.transpose(1, 2)], dim=1)


class NominalPath(nn.Module):
    """The nominal IK's coarse future path from the proprio vector: (N, P) -> (N, steps, nq) [rad].

    Args:
        chain: the robot's kinematic chain (flange = its ``ee_frame``; joint axes and limits).
        ik: the nominal IK's gains and limits (the training world's: ``world.nominal_ik_config``).
        dt: control period [s].
        steps: path poses.
        stride_ticks: control ticks per step (each IK step is ``stride_ticks * dt`` long).
    """

    q_lower: torch.Tensor
    q_upper: torch.Tensor
    dq_max: torch.Tensor
    axes: torch.Tensor

    def __init__(
        self, chain: KinematicChain, ik: NominalIKConfig, dt: float, steps: int, stride_ticks: int
    ) -> None:
        super().__init__()
        self.ik = ik
        self.nq = int(chain.nq)
        self.step_s = float(dt) * int(stride_ticks)
        self.steps = int(steps)
        f = torch.float32
        self.register_buffer("q_lower", torch.as_tensor(chain.q_lower, dtype=f), persistent=False)
        self.register_buffer("q_upper", torch.as_tensor(chain.q_upper, dtype=f), persistent=False)
        self.register_buffer("dq_max", torch.as_tensor(chain.dq_max, dtype=f), persistent=False)
        self.register_buffer("axes", torch.as_tensor(chain.axes, dtype=f), persistent=False)

    @classmethod
    def from_workcell(cls, wc: Workcell, chain: KinematicChain, steps: int, stride_ticks: int) -> NominalPath:
        """The training world's nominal IK (``WorldConfig`` defaults) for ``wc``."""
        from toolaware_core.world.config import WorldConfig
        from toolaware_core.world.nominal_ik import nominal_ik_config

        w = WorldConfig()
        return cls(chain, nominal_ik_config(wc, w.ik_gain, w.ik_speed_margin), wc.dt, steps, stride_ticks)

    def forward(
        self, proprio: torch.Tensor, geometry: SelfDistance, target_velocity: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(N, steps, nq) joint positions after 1 .. ``steps`` coarse IK steps [rad]; ``geometry`` is the
        model's self distance of the same chain (its joint frames give the kinematics).
        ``target_velocity`` (N, 3) [m/s]: step k (1 .. ``steps``) steers toward the target moved on by
        k step lengths at that velocity (its orientation kept); None: toward the target as it is."""
        kin = _GeometryJacobian(geometry, self.axes)
        q = proprio[:, : self.nq]
        T_now = target_pose_from_proprio(proprio, self.nq)
        out = []
        for k in range(self.steps):
            T_target = T_now
            if target_velocity is not None:
                T_target = T_now.clone()
                T_target[:, :3, 3] = T_now[:, :3, 3] + target_velocity * (self.step_s * (k + 1))
            q = diff_ik_step_batched(
                kin,  # type: ignore[arg-type]
                q,
                T_target,
                self.step_s,
                self.q_lower,
                self.q_upper,
                self.dq_max,
                self.ik,
            )
            out.append(q)
        return torch.stack(out, dim=1)


def _cells_of(union: torch.Tensor) -> torch.Tensor:
    """(N, K) indices of cells that cover every env's cells of ``union`` (N, M) bool. Batch 1: its
    cells (and cell 0, so that K >= 1); else the first K of each env's row sorted with its cells first,
    K = the largest count; the whole grid while tracing a batch > 1 (a count would be baked in)."""
    n, m = union.shape
    if n == 1:
        i = torch.nonzero(union[0]).reshape(1, -1)
        return torch.cat([i, torch.zeros(1, 1, dtype=i.dtype, device=i.device)], dim=1)
    if torch.jit.is_tracing():
        return torch.arange(m, device=union.device).expand(n, m)
    k = max(int(union.sum(-1).max()), 1)
    return union.to(torch.float32).topk(k, dim=-1).indices


def path_clearances(
    self_distance: SelfDistance,
    proprio: torch.Tensor,
    path_q: torch.Tensor,
    cells: list[torch.Tensor],
    clip_m: float,
) -> torch.Tensor:
    """(N, 2 S K) critic features: for each cell set s (``cells``: (N, M) bool each) and each path pose k,
    the distance of the body capsules (first K of the set) and of the tool box (next K) to the nearest
    cell of the set [m], clipped to [0, clip_m] and divided by it (1 = nothing within clip_m). Only the
    sets' cells are measured (they are few; the grid's other cells cannot count).

    Args:
        self_distance: the model's voxel distance to body and tool box.
        proprio: (N, P) proprio vector (its tool box is used at every pose).
        path_q: (N, K, nq) path joint positions [rad] (:class:`NominalPath`).
        cells: the cell sets (N, M) bool.
    """
    n, k, nq = path_q.shape
    union = cells[0]
    for c in cells[1:]:
        union = union | c
    idx = _cells_of(union)  # (N, L) cells to measure
    pk = proprio[:, None].expand(n, k, proprio.shape[1])
    pk = torch.cat([path_q, pk[..., nq:]], dim=-1).reshape(n * k, -1)
    d_body, d_tool = self_distance.parts_at(pk, idx.repeat_interleave(k, dim=0))  # (N K, L)
    out = []
    for c in cells:
        ok = torch.gather(c, 1, idx).repeat_interleave(k, dim=0)
        for d in (d_body, d_tool):
            near = d.masked_fill(~ok, clip_m).amin(-1)
            out.append(near.clamp(0.0, clip_m).reshape(n, k) / clip_m)
    return torch.cat(out, dim=-1)


__all__ = ["NominalPath", "path_clearances", "target_pose_from_proprio"]
