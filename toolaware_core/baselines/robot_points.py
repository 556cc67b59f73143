"""Collision spheres on the robot's capsules and tool box, posed in batch with torch FK.

The baselines (APF, MPPI) see the robot as a set of spheres: each capsule is covered by spheres
of its radius placed along its segment no further apart than ``spacing * radius``; the tool box
(flange frame) by spheres of radius ``min(size) / 2`` on a grid over the box. The clearance of
the robot is ``min_k (sdf(c_k) - r_k)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from toolaware_core.robot.chain import KinematicChain
from toolaware_core.robot.fk_torch import BatchedKinematics


@dataclass(frozen=True)
class SphereSet:
    """Spheres attached to joint frames of a chain."""

    joint: np.ndarray
    """(P,) int index of the joint frame each sphere moves with (-1 = base)."""
    p_joint: np.ndarray
    """(P, 3) sphere centres in their joint frame [m]."""
    radius: np.ndarray
    """(P,) radii [m]."""
    is_tool: np.ndarray
    """(P,) bool, True for spheres of the tool box."""


def capsule_spheres(chain: KinematicChain, spacing: float = 1.0, min_joint: int = 1) -> SphereSet:
    """Spheres covering the capsules of the chain (``spacing`` in units of the capsule radius).

    Capsules moving with a joint frame below ``min_joint`` are left out: by default the base and
    the first link, which only turn about the base's vertical axis, cannot evade and rest on the table.
    """
    joints, centres, radii = [], [], []
    for c in chain.capsules:
        j = chain.link_joint[c.link]
        if j < min_joint:
            continue
        T = chain.T_joint_link[c.link]
        p0 = T[:3, :3] @ c.p0 + T[:3, 3]
        p1 = T[:3, :3] @ c.p1 + T[:3, 3]
        n = max(2, math.ceil(float(np.linalg.norm(p1 - p0)) / (spacing * c.radius)) + 1)
        for t in np.linspace(0.0, 1.0, n):
            joints.append(j)
            centres.append(p0 + t * (p1 - p0))
            radii.append(c.radius)
    return SphereSet(np.array(joints), np.array(centres), np.array(radii), np.zeros(len(joints), bool))


def tool_spheres(
    chain: KinematicChain, size: tuple[float, float, float], offset: tuple[float, float, float]
) -> SphereSet:
    """Spheres covering a tool box of edge lengths ``size`` centred at ``offset`` in the flange frame [m]."""
    size_a = np.asarray(size, float)
    r = float(size_a.min()) / 2
    inner = np.maximum(size_a - 2 * r, 0.0)
    axes = [
        np.linspace(-e / 2, e / 2, max(1, math.ceil(e / r) + 1)) if e > 1e-9 else np.zeros(1) for e in inner
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3) + np.asarray(offset, float)
    T = chain.T_joint_link[chain.ee_frame]
    pts = grid @ T[:3, :3].T + T[:3, 3]
    j = chain.link_joint[chain.ee_frame]
    n = len(pts)
    return SphereSet(np.full(n, j), pts, np.full(n, r), np.ones(n, bool))


def merge(a: SphereSet, b: SphereSet) -> SphereSet:
    """Concatenation of two sphere sets."""
    return SphereSet(
        np.concatenate([a.joint, b.joint]),
        np.concatenate([a.p_joint, b.p_joint]),
        np.concatenate([a.radius, b.radius]),
        np.concatenate([a.is_tool, b.is_tool]),
    )


class RobotSpheres:
    """Batched world-frame sphere centres of the robot (and tool) for configurations q.

    Args:
        chain: kinematic chain (its ``T_world_base`` places the spheres in the world).
        tool: (size, offset) of the tool box in the flange frame [m], or None.
        spacing: capsule sphere spacing in units of the radius.
        device, dtype: torch placement.
    """

    def __init__(
        self,
        chain: KinematicChain,
        tool: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None,
        spacing: float = 1.0,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.chain = chain
        self.kin = BatchedKinematics(chain, device=device, dtype=dtype)
        self.device, self.dtype = torch.device(device), dtype
        self.spacing = spacing
        self.set_tool(tool)
        Tw = torch.as_tensor(chain.T_world_base, dtype=dtype, device=self.device)
        self.R_world_base, self.p_world_base = Tw[:3, :3], Tw[:3, 3]

    def set_tool(self, tool: tuple[tuple[float, float, float], tuple[float, float, float]] | None) -> None:
        """Replace the tool box (None: no tool)."""
        s = capsule_spheres(self.chain, self.spacing)
        if tool is not None:
            s = merge(s, tool_spheres(self.chain, tool[0], tool[1]))
        self.spheres = s
        self.joint = torch.as_tensor(s.joint, device=self.device)
        self.p_joint = torch.as_tensor(s.p_joint, dtype=self.dtype, device=self.device)
        self.radius = torch.as_tensor(s.radius, dtype=self.dtype, device=self.device)

    @property
    def count(self) -> int:
        """Number of spheres P."""
        return int(self.radius.shape[0])

    def joint_transforms(self, q: torch.Tensor) -> torch.Tensor:
        """T_base_joint (N, nj, 4, 4), as BatchedKinematics but without in-place ops (autograd-safe)."""
        kin = self.kin
        n = q.shape[0]
        bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=self.dtype, device=self.device).expand(n, 1, 4)
        zero = torch.zeros(n, 3, 1, dtype=self.dtype, device=self.device)
        out: list[torch.Tensor] = []
        for j in range(kin.nq):
            R = kin._rot(kin.axes[j], q[:, j])
            Rj = torch.cat([torch.cat([R, zero], dim=2), bottom], dim=1)
            Tj = kin.T_parent_joint[j] @ Rj
            p = kin.parents[j]
            out.append(Tj if p < 0 else out[p] @ Tj)
        return torch.stack(out, dim=1)

    def centres(self, q: torch.Tensor) -> torch.Tensor:
        """Sphere centres (N, P, 3), world frame [m], for q (N, nq) [rad] (differentiable in q)."""
        Tj = self.joint_transforms(q)  # (N, nj, 4, 4)
        n = q.shape[0]
        eye = torch.eye(4, dtype=self.dtype, device=self.device).expand(n, 1, 4, 4)
        Tall = torch.cat([eye, Tj], dim=1)  # index 0 = base
        T = Tall[:, self.joint + 1]  # (N, P, 4, 4)
        p_base = torch.einsum("npab,pb->npa", T[..., :3, :3], self.p_joint) + T[..., :3, 3]
        return p_base @ self.R_world_base.T + self.p_world_base
