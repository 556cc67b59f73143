"""The critic's path look-ahead: where the nominal controller will take the arm, and how close it passes
the perceived obstacles on the way (``PerceptionConfig.critic_path``).

The critic predicts "a violation within the next 0.5 s under the nominal controller". Ranked against
that label on held-out episodes (docs/perception.md, session 21), the true distance along the nominal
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


class NominalPath(nn.Module):
    """The nominal IK's coarse future path from the proprio vector: (N, P) -> (N, steps, nq) [rad].

    Args:
        chain: the robot's kinematic chain (flange = its ``ee_frame``).
        ik: the nominal IK's gains and limits (the training world's: ``world.nominal_ik_config``).
        dt: control period [s].
        steps: path poses.
        stride_ticks: control ticks per step (each IK step is ``stride_ticks * dt`` long).
    """

    q_lower: torch.Tensor
    q_upper: torch.Tensor
    dq_max: torch.Tensor

    def __init__(
        self, chain: KinematicChain, ik: NominalIKConfig, dt: float, steps: int, stride_ticks: int
    ) -> None:
        super().__init__()
        self.chain = chain
        self.ik = ik
        self.nq = int(chain.nq)
        self.step_s = float(dt) * int(stride_ticks)
        self.steps = int(steps)
        self.register_buffer("q_lower", torch.as_tensor(chain.q_lower, dtype=torch.float32), persistent=False)
        self.register_buffer("q_upper", torch.as_tensor(chain.q_upper, dtype=torch.float32), persistent=False)
        self.register_buffer("dq_max", torch.as_tensor(chain.dq_max, dtype=torch.float32), persistent=False)
        self._kin: dict[str, object] = {}

    @classmethod
    def from_workcell(cls, wc: Workcell, chain: KinematicChain, steps: int, stride_ticks: int) -> NominalPath:
        """The training world's nominal IK (``WorldConfig`` defaults) for ``wc``."""
        from toolaware_core.world.config import WorldConfig
        from toolaware_core.world.nominal_ik import nominal_ik_config

        w = WorldConfig()
        return cls(chain, nominal_ik_config(wc, w.ik_gain, w.ik_speed_margin), wc.dt, steps, stride_ticks)

    def _kinematics(self, device: torch.device) -> object:
        key = str(device)
        if key not in self._kin:
            from toolaware_core.robot.fk_torch import BatchedKinematics

            self._kin[key] = BatchedKinematics(self.chain, device=device, dtype=torch.float32)
        return self._kin[key]

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        """(N, steps, nq) joint positions after 1 .. ``steps`` coarse IK steps [rad]."""
        kin = self._kinematics(proprio.device)
        q = proprio[:, : self.nq]
        T_target = target_pose_from_proprio(proprio, self.nq)
        out = []
        for _ in range(self.steps):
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


def path_clearances(
    self_distance: SelfDistance,
    proprio: torch.Tensor,
    path_q: torch.Tensor,
    cells: list[torch.Tensor],
    clip_m: float,
) -> torch.Tensor:
    """(N, 2 S K) critic features: for each cell set s (``cells``: (N, M) bool each) and each path pose k,
    the distance of the body capsules (first K of the set) and of the tool box (next K) to the nearest
    cell of the set [m], clipped to [0, clip_m] and divided by it (1 = nothing within clip_m).

    Args:
        self_distance: the model's voxel distance to body and tool box.
        proprio: (N, P) proprio vector (its tool box is used at every pose).
        path_q: (N, K, nq) path joint positions [rad] (:class:`NominalPath`).
        cells: the cell sets (N, M) bool.
    """
    n, k, nq = path_q.shape
    pk = proprio[:, None].expand(n, k, proprio.shape[1])
    pk = torch.cat([path_q, pk[..., nq:]], dim=-1).reshape(n * k, -1)
    d_body, d_tool = self_distance.parts(pk)  # (N K, M)
    out = []
    for c in cells:
        ok = c[:, None].expand(n, k, c.shape[-1]).reshape(n * k, -1)
        for d in (d_body, d_tool):
            near = torch.where(ok, d, torch.full_like(d, clip_m)).amin(-1)
            out.append(near.clamp(0.0, clip_m).reshape(n, k) / clip_m)
    return torch.cat(out, dim=-1)


__all__ = ["NominalPath", "path_clearances", "target_pose_from_proprio"]
