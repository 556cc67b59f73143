"""Batched forward kinematics and Jacobians in torch (N configurations, CPU or CUDA).

Built from a :class:`KinematicChain` (no pinocchio needed, so it runs on the GPU box);
``tests/robot/test_kinematics.py`` checks the numbers against pinocchio.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from toolaware_core.errors import RobotModelError
from toolaware_core.robot.chain import KinematicChain

if TYPE_CHECKING:
    from toolaware_core.robot.model import RobotModel


class BatchedKinematics:
    """FK of every joint frame and of named link frames, for a batch of configurations.

    Args:
        robot: a KinematicChain (or a RobotModel, whose chain is used).
        frames: link names to compute (default: the flange).
        device, dtype: where and in which precision to compute.
    """

    def __init__(
        self,
        robot: KinematicChain | RobotModel,
        frames: list[str] | None = None,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        chain = robot if isinstance(robot, KinematicChain) else robot.chain
        self.chain = chain
        self.device = torch.device(device)
        self.dtype = dtype
        self.nq = chain.nq
        self.parents = list(chain.parents)
        self.T_parent_joint = torch.as_tensor(chain.T_parent_joint, dtype=dtype, device=self.device)
        self.axes = torch.as_tensor(chain.axes, dtype=dtype, device=self.device)
        self.frame_names = list(frames) if frames is not None else [chain.ee_frame]
        for name in self.frame_names:
            if name not in chain.link_joint:
                raise RobotModelError(f"unknown frame {name!r}; links: {sorted(chain.link_joint)}")
        self.frame_joint = [chain.link_joint[n] for n in self.frame_names]
        fp = np.stack([chain.T_joint_link[n] for n in self.frame_names])
        self.T_joint_frame = torch.as_tensor(fp, dtype=dtype, device=self.device)

    def _rot(self, axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
        """Rodrigues rotation (N, 3, 3) about a unit axis (3,) by angles (N,)."""
        x, y, z = axis[0], axis[1], axis[2]
        c, s = torch.cos(angle), torch.sin(angle)
        C = 1 - c
        R = torch.stack(
            [
                c + x * x * C, x * y * C - z * s, x * z * C + y * s,
                y * x * C + z * s, c + y * y * C, y * z * C - x * s,
                z * x * C - y * s, z * y * C + x * s, c + z * z * C,
            ],
            dim=-1,
        )  # fmt: skip
        return R.view(-1, 3, 3)

    def joint_transforms(self, q: torch.Tensor) -> torch.Tensor:
        """T_base_joint (N, nj, 4, 4) of every joint frame (after its rotation) for q (N, nq) [rad]."""
        n = q.shape[0]
        out: list[torch.Tensor] = []
        for j in range(self.nq):
            R = self._rot(self.axes[j], q[:, j])
            Tj = self.T_parent_joint[j].expand(n, 4, 4).clone()
            Tj[:, :3, :3] = Tj[:, :3, :3] @ R
            p = self.parents[j]
            out.append(Tj if p < 0 else out[p] @ Tj)
        return torch.stack(out, dim=1)

    def frame_transforms(self, q: torch.Tensor, T_joints: torch.Tensor | None = None) -> torch.Tensor:
        """T_base_frame (N, n_frames, 4, 4) of the frames named at construction."""
        if T_joints is None:
            T_joints = self.joint_transforms(q)
        n = q.shape[0]
        eye = torch.eye(4, dtype=self.dtype, device=self.device).expand(n, 4, 4)
        outs = []
        for k, j in enumerate(self.frame_joint):
            parent = eye if j < 0 else T_joints[:, j]
            outs.append(parent @ self.T_joint_frame[k])
        return torch.stack(outs, dim=1)

    def jacobian(
        self, q: torch.Tensor, frame_index: int = 0, T_joints: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Frame pose and geometric Jacobian in the base frame (pinocchio's LOCAL_WORLD_ALIGNED).

        Returns:
            T_base_frame (N, 4, 4) and J (N, 6, nq): rows 0-2 linear velocity of the frame origin,
            rows 3-5 angular velocity, both in base-frame axes. Assumes a serial chain.
        """
        if T_joints is None:
            T_joints = self.joint_transforms(q)
        T = self.frame_transforms(q, T_joints)[:, frame_index]
        p_ee = T[:, :3, 3]
        z = torch.einsum("njab,jb->nja", T_joints[:, :, :3, :3], self.axes)  # (N, nj, 3)
        p = T_joints[:, :, :3, 3]
        lin = torch.cross(z, p_ee[:, None, :] - p, dim=-1)
        return T, torch.cat([lin.transpose(1, 2), z.transpose(1, 2)], dim=1)
