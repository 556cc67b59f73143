"""Batched forward kinematics and Jacobians in torch (N configurations, CPU or CUDA).

Built from the pinocchio model so that both agree by construction of the same joint placements;
``tests/robot/test_fk_torch.py`` checks the numbers against pinocchio.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import torch

from toolaware_core.errors import RobotModelError
from toolaware_core.robot.model import RobotModel


def _joint_axis(jm: pin.JointModel) -> np.ndarray:
    name = jm.shortname()
    fixed = {"JointModelRX": (1, 0, 0), "JointModelRY": (0, 1, 0), "JointModelRZ": (0, 0, 1)}
    if name in fixed:
        return np.array(fixed[name], float)
    if name == "JointModelRevoluteUnaligned":
        return np.asarray(jm.axis, float)
    raise RobotModelError(f"batched FK supports revolute joints only, got {name}")


class BatchedKinematics:
    """FK of every joint frame and of named frames, for a batch of configurations.

    Args:
        robot: the robot model.
        frames: names of extra (fixed) frames to compute, e.g. the flange and capsule links.
        device, dtype: where and in which precision to compute.
    """

    def __init__(
        self,
        robot: RobotModel,
        frames: list[str] | None = None,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        m = robot.model
        self.device = torch.device(device)
        self.dtype = dtype
        self.nq = int(m.nq)
        self.parents = [int(m.parents[i]) for i in range(1, m.njoints)]  # 0 = universe (base)
        self.q_index = [int(m.joints[i].idx_q) for i in range(1, m.njoints)]
        placements = np.stack([m.jointPlacements[i].homogeneous for i in range(1, m.njoints)])
        axes = np.stack([_joint_axis(m.joints[i]) for i in range(1, m.njoints)])
        self.T_parent_joint = torch.as_tensor(placements, dtype=dtype, device=self.device)
        self.axes = torch.as_tensor(axes, dtype=dtype, device=self.device)
        self.frame_names = list(frames) if frames is not None else [robot.ee_frame]
        fj, fp = [], []
        for name in self.frame_names:
            if not m.existFrame(name):
                raise RobotModelError(f"unknown frame {name!r}")
            f = m.frames[m.getFrameId(name)]
            fj.append(int(f.parentJoint))
            fp.append(f.placement.homogeneous)
        self.frame_joint = fj
        self.T_joint_frame = torch.as_tensor(np.stack(fp), dtype=dtype, device=self.device)

    def _rot(self, axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
        """Rodrigues rotation (N, 3, 3) about a unit axis (3,) by angles (N,)."""
        x, y, z = axis[0], axis[1], axis[2]
        c, s = torch.cos(angle), torch.sin(angle)
        C = 1 - c
        R = torch.stack(
            [
                c + x * x * C,
                x * y * C - z * s,
                x * z * C + y * s,
                y * x * C + z * s,
                c + y * y * C,
                y * z * C - x * s,
                z * x * C - y * s,
                z * y * C + x * s,
                c + z * z * C,
            ],
            dim=-1,
        )
        return R.view(-1, 3, 3)

    def joint_transforms(self, q: torch.Tensor) -> torch.Tensor:
        """T_base_joint (N, nj, 4, 4) of every joint frame (after its rotation) for q (N, nq) [rad]."""
        n = q.shape[0]
        out: list[torch.Tensor] = []
        for j in range(len(self.parents)):
            R = self._rot(self.axes[j], q[:, self.q_index[j]])
            Tj = self.T_parent_joint[j].expand(n, 4, 4).clone()
            Tj[:, :3, :3] = Tj[:, :3, :3] @ R
            p = self.parents[j]
            out.append(Tj if p == 0 else out[p - 1] @ Tj)
        return torch.stack(out, dim=1)

    def frame_transforms(self, q: torch.Tensor, T_joints: torch.Tensor | None = None) -> torch.Tensor:
        """T_base_frame (N, n_frames, 4, 4) of the frames named at construction."""
        if T_joints is None:
            T_joints = self.joint_transforms(q)
        n = q.shape[0]
        eye = torch.eye(4, dtype=self.dtype, device=self.device).expand(n, 4, 4)
        outs = []
        for k, j in enumerate(self.frame_joint):
            parent = eye if j == 0 else T_joints[:, j - 1]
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
        J = torch.zeros(q.shape[0], 6, self.nq, dtype=self.dtype, device=self.device)
        J[:, :3, self.q_index] = lin.transpose(1, 2)
        J[:, 3:, self.q_index] = z.transpose(1, 2)
        return T, J
