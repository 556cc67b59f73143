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
from toolaware_core.perception.blocks import cpu_blocks
from toolaware_core.perception.features import JOINT_HISTORY

if TYPE_CHECKING:
    from toolaware_core.robot.chain import KinematicChain
    from toolaware_core.workcell.schema import Workcell


FAR_M = 1000.0
"""Where :meth:`SelfDistance.point_parts` puts a missing point (base frame, on every axis) [m]."""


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
    cap_pts: torch.Tensor
    eye4: torch.Tensor
    cap_len: torch.Tensor
    cap_idx: torch.Tensor
    cells_sq: torch.Tensor
    cap_r: torch.Tensor
    T_joint_flange: torch.Tensor
    cells: torch.Tensor
    cells_t: torch.Tensor
    cells_h: torch.Tensor
    T_base_world: torch.Tensor

    def __init__(
        self, chain: KinematicChain, cells_base: np.ndarray, T_base_world: np.ndarray | None = None
    ) -> None:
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
        K4 = np.zeros((self.nq, 4, 4))
        K4[:, :3, :3] = K
        K2 = np.zeros((self.nq, 4, 4))
        K2[:, :3, :3] = K @ K
        self.register_buffer("K", torch.as_tensor(K4, dtype=f32))
        self.register_buffer("K2", torch.as_tensor(K2, dtype=f32))
        self.register_buffer("eye4", torch.eye(4, dtype=f32))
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
        pts = np.zeros((len(p0s), 4, 2))  # homogeneous columns: [p0; 1] and [u; 0]
        if p0s:
            pts[:, :3, 0], pts[:, 3, 0], pts[:, :3, 1] = np.array(p0s), 1.0, np.array(us)
        self.register_buffer("cap_pts", torch.as_tensor(pts, dtype=f32))
        self.register_buffer("cap_len", torch.as_tensor(lens, dtype=f32))
        self.register_buffer("cap_r", torch.as_tensor([c.radius for c in chain.capsules], dtype=f32))
        self.register_buffer("cap_idx", torch.as_tensor([j + 1 for j in self.cap_joint], dtype=torch.long))
        self.flange_joint = int(chain.link_joint[chain.ee_frame])
        self.register_buffer("T_joint_flange", torch.as_tensor(chain.T_joint_link[chain.ee_frame], dtype=f32))
        cells = torch.as_tensor(cells_base.reshape(-1, 3), dtype=f32)
        self.register_buffer("cells", cells)
        self.register_buffer("cells_sq", (cells * cells).sum(-1, keepdim=True))
        # (3, M) copy for the (N, 3, M) layout; not persistent: bundles keep their state-dict keys
        self.register_buffer("cells_t", cells.t().contiguous(), persistent=False)
        # homogeneous cells [x; y; z; 1; |p|^2] (5, M) for the capsules' one product (not persistent)
        cells_h = torch.cat([cells.t(), torch.ones(1, cells.shape[0]), self.cells_sq.t()]).contiguous()
        self.register_buffer("cells_h", cells_h, persistent=False)
        self.size_slice, self.offset_slice = proprio_tool_slices(self.nq)
        Tbw = np.eye(4) if T_base_world is None else np.asarray(T_base_world, dtype=np.float64)
        # world -> base for points given in the world frame (:meth:`point_parts`); not persistent
        self.register_buffer("T_base_world", torch.as_tensor(Tbw, dtype=f32), persistent=False)

    @classmethod
    def from_workcell(cls, wc: Workcell, chain: KinematicChain | None = None) -> SelfDistance:
        """Build for ``wc`` (voxel centres moved into the robot base frame)."""
        from toolaware_core.robot import load_chain

        chain = chain if chain is not None else load_chain(wc)
        T_world_base = make_transform(wc.robot.base.xyz, wc.robot.base.rpy)
        cw = voxel_centres_world(wc)
        Tinv = np.linalg.inv(T_world_base)
        cb = cw @ Tinv[:3, :3].T + Tinv[:3, 3]
        return cls(chain, cb, Tinv)

    def joint_frames(self, q: torch.Tensor) -> torch.Tensor:
        """T_base_joint (N, nq + 1, 4, 4) of every joint frame (after its rotation); index 0 is the base."""
        s, c = torch.sin(q)[..., None, None], torch.cos(q)[..., None, None]
        A = self.T_parent_joint @ (self.eye4 + s * self.K + (1 - c) * self.K2)  # (N, nq, 4, 4) Rodrigues
        Ts = [self.eye4.expand(q.shape[0], 4, 4)]
        for j in range(self.nq):
            Ts.append(Ts[self.parents[j] + 1] @ A[:, j])
        return torch.stack(Ts, dim=1)

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        """Signed distance (N, nx, ny, nz) [m] of each voxel centre to body or tool (negative inside)."""
        d_body, d_tool = self.parts(proprio)
        return torch.minimum(d_body, d_tool).reshape(proprio.shape[0], *self.grid_shape)

    def parts(self, proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Signed distances (N, M) [m] of the M voxel centres to the body capsules and to the tool box.

        Point-segment distance without (N, C, M, 3) temporaries: with a = segment start, w = unit axis,
        |p - a|^2 = |p|^2 - 2 p.a + |a|^2 and s = p.w - a.w, the closest point is at t = clip(s, 0, L)
        and d^2 = |p - a|^2 - t (2 s - t). Tensors are laid out (N, C, M) / (N, 3, M), the M cells
        contiguous and innermost (a short strided inner axis made each elementwise op ~10x slower).
        """
        d_caps, d_tool = self.capsule_parts(proprio)
        return d_caps.amin(dim=1), d_tool

    def capsule_parts(self, proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Signed distances [m] of the M voxel centres to each body capsule (N, C, M) and to the tool box
        (N, M); :meth:`parts` takes the minimum over the capsules. On the CPU a large batch runs in env
        blocks (``perception/blocks.py``)."""
        blocks = cpu_blocks(proprio.shape[0], proprio.device)
        if blocks is None:
            return self._capsule_parts_block(proprio)
        outs = [self._capsule_parts_block(proprio[b]) for b in blocks]
        return torch.cat([o[0] for o in outs]), torch.cat([o[1] for o in outs])

    def parts_at(self, proprio: torch.Tensor, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """As :meth:`parts`, for some cells of each env only: ``idx`` (N, K) cell indices -> signed
        distances (N, K) [m] of those cells to the body capsules and to the tool box."""
        cells_h = self.cells_h[:, idx].permute(1, 0, 2)  # (N, 5, K)
        d_caps, d_tool = self._capsule_parts_block(proprio, cells_h, cells_h[:, :3])
        return d_caps.amin(dim=1), d_tool

    def point_parts(self, proprio: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Signed distances (N, P) [m] of each env's points (N, P, 3), *world* frame, to the body capsules
        and to the tool box (as :meth:`parts` for the cells). A non-finite point (a row of ``inf``: no
        point, ``near_points``' convention) reads ``FAR_M`` or more from both."""
        R, t = self.T_base_world[:3, :3], self.T_base_world[:3, 3]
        ok = torch.isfinite(points).all(-1, keepdim=True)
        pb = torch.where(ok, points, torch.zeros_like(points)) @ R.t() + t
        pb = torch.where(ok, pb, torch.full_like(pb, FAR_M))  # (N, P, 3) base frame
        h = torch.cat([pb, torch.ones_like(pb[..., :1]), (pb * pb).sum(-1, keepdim=True)], -1).transpose(1, 2)
        d_caps, d_tool = self._capsule_parts_block(proprio, h, h[:, :3])
        return d_caps.amin(dim=1), d_tool

    def _capsule_parts_block(
        self, proprio: torch.Tensor, cells_h: torch.Tensor | None = None, cells_t: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`capsule_parts` on one block of envs; ``cells_h`` (N, 5, K) and ``cells_t`` (N, 3, K)
        give each env its own cells (default: the grid's, (5, M) and (3, M))."""
        cells_h = self.cells_h if cells_h is None else cells_h
        cells_t = self.cells_t if cells_t is None else cells_t
        T_all = self.joint_frames(proprio[:, : self.nq])
        aw = T_all[:, self.cap_idx] @ self.cap_pts  # (N, C, 4, 2)
        a, w = aw[..., :3, 0], aw[..., :3, 1]  # (N, C, 3) segment start and unit axis, base frame
        n, nc = a.shape[0], a.shape[1]
        # |p - a|^2 = [-2a, |a|^2, 1] . [p, 1, |p|^2] and s = [w, -a.w, 0] . [p, 1, |p|^2]: one product
        # with the homogeneous cells (5, M) gives both, (N, 2C, M)
        one = torch.ones(n, nc, 1, dtype=a.dtype, device=a.device)
        rows = torch.cat(
            [
                torch.cat([-2 * a, (a * a).sum(-1, keepdim=True), one], dim=-1),
                torch.cat([w, -(a * w).sum(-1, keepdim=True), torch.zeros_like(one)], dim=-1),
            ],
            dim=1,
        )
        ap2_s = rows @ cells_h
        ap2, s = ap2_s[:, :nc], ap2_s[:, nc:]
        t = torch.minimum(s.clamp_min(0.0), self.cap_len[:, None])
        if torch.is_grad_enabled() and proprio.requires_grad:
            d2 = ap2 - t * (2 * s - t)
            d_caps = d2.clamp_min(0.0).sqrt() - self.cap_r[:, None]  # (N, C, M)
        else:  # the same in place: these (N, C, M) passes are memory-bound
            d_caps = ap2.addcmul_(t, torch.sub(t, s, alpha=2))  # |p - a|^2 + t (t - 2 s)
            d_caps = d_caps.clamp_min_(0.0).sqrt_().sub_(self.cap_r[:, None])
        # Tool box in the flange frame: local = R^T (p - t) - offset.
        Tf = T_all[:, self.flange_joint + 1] @ self.T_joint_flange
        Rt = Tf[:, :3, :3].transpose(1, 2)
        t_local = (Rt @ Tf[:, :3, 3:])[..., 0] + proprio[:, self.offset_slice]  # (N, 3)
        local = Rt @ cells_t - t_local[..., None]  # (N, 3, M)
        qd = local.abs() - proprio[:, self.size_slice, None] / 2
        out = qd.clamp_min(0)
        d_tool = (out * out).sum(1).sqrt() + qd.amax(dim=1).clamp_max(0)
        return d_caps, d_tool
