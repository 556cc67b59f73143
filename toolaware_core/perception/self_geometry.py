"""Distance from every voxel centre to the robot's own body and tool box, from proprioception alone.

The robot is approximated by its collision capsules (``KinematicChain.capsules``), the tool by the box
of the proprioception (flange frame). For joint positions q (N, nq) and a tool box, the distance of
voxel centre p is

    d(p) = min( min_c |p - seg_c(q)| - r_c ,  sdf_box(R_fl^T (p - t_fl) - offset, size / 2) )  [m]

(negative inside). The perception model gets it as an input channel, and the evaluation uses it to find
the cells the camera sees on the robot and the tool. Torch only (no pinocchio): it runs on the GPU box.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from toolaware_core.geometry.transforms import make_transform
from toolaware_core.perception.features import JOINT_HISTORY

if TYPE_CHECKING:
    from toolaware_core.robot.chain import KinematicChain
    from toolaware_core.workcell.schema import Workcell


def voxel_centres_world(wc: Workcell) -> np.ndarray:
    """(nx, ny, nz, 3) voxel centres in the world frame [m] (docs/interfaces.md rule)."""
    ws = wc.workspace
    axes = [(-s / 2 + (np.arange(n) + 0.5) * ws.resolution) for s, n in zip(ws.size, ws.grid_shape)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    T = make_transform(ws.pose.xyz, ws.pose.rpy)
    return g @ T[:3, :3].T + T[:3, 3]  # type: ignore[no-any-return]


def proprio_tool_slices(nq: int) -> tuple[slice, slice]:
    """Where tool_size and tool_offset sit in the proprio vector (layout of ``build_proprio``)."""
    start = JOINT_HISTORY * nq + 18
    return slice(start, start + 3), slice(start + 3, start + 6)


class SelfDistance(nn.Module):
    """Voxel distance to the robot capsules and the tool box (N, nx, ny, nz) [m], negative inside.

    Args:
        chain: the robot (capsules, joint placements, flange).
        cells_base: (nx, ny, nz, 3) voxel centres in the robot base frame [m].
    """

    T_parent_joint: torch.Tensor
    K: torch.Tensor
    K2: torch.Tensor
    cap_p0: torch.Tensor
    cap_u: torch.Tensor
    cap_len: torch.Tensor
    cap_idx: torch.Tensor
    cells_sq: torch.Tensor
    cap_r: torch.Tensor
    T_joint_flange: torch.Tensor
    cells: torch.Tensor

    def __init__(self, chain: KinematicChain, cells_base: np.ndarray) -> None:
        super().__init__()
        self.nq = chain.nq
        self.grid_shape = tuple(int(s) for s in cells_base.shape[:3])
        self.parents = [int(p) for p in chain.parents]
        a = np.asarray(chain.axes, dtype=np.float64)
        K = np.zeros((self.nq, 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = a[:, 2], -a[:, 1], a[:, 0]
        f32 = torch.float32
        self.register_buffer("T_parent_joint", torch.as_tensor(chain.T_parent_joint, dtype=f32))
        self.register_buffer("K", torch.as_tensor(K, dtype=f32))
        self.register_buffer("K2", torch.as_tensor(K @ K, dtype=f32))
        # Capsules in the frame of the joint their link hangs from (-1: base): start point p0,
        # unit axis u and length L, so that seg(t) = p0 + t u, t in [0, L].
        self.cap_joint = [int(chain.link_joint[c.link]) for c in chain.capsules]
        p0s, us, lens = [], [], []
        for c in chain.capsules:
            T = chain.T_joint_link[c.link]
            a = T[:3, :3] @ c.p0 + T[:3, 3]
            b = T[:3, :3] @ c.p1 + T[:3, 3]
            L = float(np.linalg.norm(b - a))
            p0s.append(a)
            us.append((b - a) / L if L > 1e-9 else np.array([0.0, 0.0, 1.0]))
            lens.append(L)
        self.register_buffer("cap_p0", torch.as_tensor(np.array(p0s), dtype=f32).reshape(-1, 3))
        self.register_buffer("cap_u", torch.as_tensor(np.array(us), dtype=f32).reshape(-1, 3))
        self.register_buffer("cap_len", torch.as_tensor(lens, dtype=f32))
        self.register_buffer("cap_r", torch.as_tensor([c.radius for c in chain.capsules], dtype=f32))
        self.register_buffer("cap_idx", torch.as_tensor([j + 1 for j in self.cap_joint], dtype=torch.long))
        self.flange_joint = int(chain.link_joint[chain.ee_frame])
        self.register_buffer("T_joint_flange", torch.as_tensor(chain.T_joint_link[chain.ee_frame], dtype=f32))
        cells = torch.as_tensor(cells_base.reshape(-1, 3), dtype=f32)
        self.register_buffer("cells", cells)
        self.register_buffer("cells_sq", (cells * cells).sum(-1, keepdim=True))
        self.size_slice, self.offset_slice = proprio_tool_slices(self.nq)

    @classmethod
    def from_workcell(cls, wc: Workcell, chain: KinematicChain | None = None) -> SelfDistance:
        """Build for ``wc`` (voxel centres moved into the robot base frame)."""
        from toolaware_core.robot import load_chain

        chain = chain if chain is not None else load_chain(wc)
        T_world_base = make_transform(wc.robot.base.xyz, wc.robot.base.rpy)
        cw = voxel_centres_world(wc)
        Tinv = np.linalg.inv(T_world_base)
        cb = cw @ Tinv[:3, :3].T + Tinv[:3, 3]
        return cls(chain, cb)

    def joint_frames(self, q: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Rotations (N, 3, 3) and origins (N, 3) of every joint frame in the base frame."""
        s, c = torch.sin(q)[..., None, None], torch.cos(q)[..., None, None]
        Rq = torch.eye(3, dtype=q.dtype, device=q.device) + s * self.K + (1 - c) * self.K2  # (N, nq, 3, 3)
        Rpj = self.T_parent_joint[:, :3, :3]
        tpj = self.T_parent_joint[:, :3, 3]
        Rs: list[torch.Tensor] = []
        ts: list[torch.Tensor] = []
        for j in range(self.nq):
            Rl = Rpj[j] @ Rq[:, j]
            p = self.parents[j]
            if p < 0:
                Rs.append(Rl)
                ts.append(tpj[j].expand(q.shape[0], 3))
            else:
                Rs.append(Rs[p] @ Rl)
                ts.append(ts[p] + Rs[p] @ tpj[j])
        return Rs, ts

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        """Signed distance (N, nx, ny, nz) [m] of each voxel centre to body or tool (negative inside).

        Point-segment distance without (N, C, M, 3) temporaries: with a = segment start, w = unit axis,
        |p - a|^2 = |p|^2 - 2 p.a + |a|^2 and s = p.w - a.w, the closest point is at t = clip(s, 0, L)
        and d^2 = |p - a|^2 - t (2 s - t).
        """
        n = proprio.shape[0]
        q = proprio[:, : self.nq]
        Rs, ts = self.joint_frames(q)
        eye = torch.eye(3, dtype=q.dtype, device=q.device).expand(n, 3, 3)
        zero = torch.zeros(n, 3, dtype=q.dtype, device=q.device)
        R_all = torch.stack([eye, *Rs], dim=1)  # index 0 = base
        t_all = torch.stack([zero, *ts], dim=1)
        Rc, tc = R_all[:, self.cap_idx], t_all[:, self.cap_idx]  # (N, C, 3, 3), (N, C, 3)
        a = (Rc @ self.cap_p0[None, :, :, None]).squeeze(-1) + tc  # (N, C, 3) base frame
        w = (Rc @ self.cap_u[None, :, :, None]).squeeze(-1)
        pa_pw = self.cells @ torch.cat([a, w], dim=1).transpose(1, 2)  # (N, M, 2C)
        nc = a.shape[1]
        pa, pw = pa_pw[..., :nc], pa_pw[..., nc:]
        ap2 = self.cells_sq - 2 * pa + (a * a).sum(-1)[:, None]
        s = pw - (a * w).sum(-1)[:, None]
        t = torch.minimum(s.clamp_min(0.0), self.cap_len)
        d_caps = (ap2 - t * (2 * s - t)).clamp_min(0.0).sqrt() - self.cap_r
        d_body = d_caps.min(dim=-1).values  # (N, M)
        # Tool box in the flange frame: local = R^T (p - t) - offset.
        jf = self.flange_joint
        Rf = Rs[jf] @ self.T_joint_flange[:3, :3]
        tf = ts[jf] + Rs[jf] @ self.T_joint_flange[:3, 3]
        size = proprio[:, self.size_slice]
        off = proprio[:, self.offset_slice]
        shift = (tf[:, None] @ Rf) + off[:, None]  # (N, 1, 3)
        local = self.cells @ Rf - shift  # (N, M, 3)
        qd = local.abs() - size[:, None] / 2
        d_tool = qd.clamp_min(0).norm(dim=-1) + qd.max(dim=-1).values.clamp_max(0)
        return torch.minimum(d_body, d_tool).reshape(n, *self.grid_shape)
