"""A batch-1 inference graph of :class:`~toolaware_core.perception.model.PerceptionModel` for the CPU.

Same function as the model's ``forward`` (same weights; outputs agree to float32 rounding, a test
checks it), written for one sample with far fewer and cheaper ops, because at batch 1 on one CPU
thread the model's cost is per-op overhead, not arithmetic:

- every tensor is 2-D with the voxel index M innermost and contiguous (no (M, C) layouts with a
  short, strided inner dimension);
- the three 3D convolutions are one gather (precomputed im2col indices into the flattened input,
  with a trailing zero for the padding) and one ``addmm`` each;
- the proprio normalization is folded into the first MLP layer: W [h; (p - mu) / sigma] + b =
  [W_h, W_p / sigma] [h; p] + (b - W_p mu / sigma);
- the nearest upsamplings are one ``index_select`` each;
- the self-distance channel uses the same point-segment formula as
  :class:`~toolaware_core.perception.self_geometry.SelfDistance` on (C, M) tensors;
- the critic's proximity features (``config.critic_proximity``) as ``PerceptionModel.proximity_features``;
- the critic's path look-ahead (``config.critic_path``): the path poses' capsule and box rows come with
  the self distance's (:meth:`Batch1Graph.self_coefficients`, or the warp launch of
  :class:`~toolaware_core.perception.self_kinematics.SelfKinematics`), and only the cells of the two
  measured sets are measured, as ``path_lookahead.path_clearances`` does at batch 1;
- the critic's near-point features (``config.critic_near_points``): the 64 points in the base frame as
  homogeneous columns [x; y; z; 1; |p|^2], measured by the same rows as the cells, at the current pose
  and at each path pose (``PerceptionModel.near_point_features``).

:class:`~toolaware_core.perception.model.FrozenPerception` traces and freezes this graph when the
model is one it supports (:func:`supports`), else the model's own forward.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from toolaware_core.perception.features import JOINT_HISTORY
from toolaware_core.perception.self_geometry import FAR_M

if TYPE_CHECKING:
    from toolaware_core.perception.model import PerceptionModel
    from toolaware_core.perception.path_lookahead import NominalPath


def supports(model: PerceptionModel) -> bool:
    """Whether :class:`Batch1Graph` computes this model's function (else use its own forward)."""
    cfg = model.config
    names = ("conv1", "conv2", "conv3", "mlp", "dec", "cell1", "cell2", "critic")
    if not all(hasattr(model, k) for k in names):
        return False
    if getattr(model, "proximity", False) and not hasattr(model, "proximity_radii"):
        return False
    if getattr(model, "measured", False) and not hasattr(model, "measured_radii"):
        return False
    if getattr(model, "path", False) and getattr(model, "motion", False):  # both: the model's forward
        return False
    if len(model.mlp) != 3 or not isinstance(model.mlp[1], nn.ELU) or len(model.critic) != 3:
        return False
    sd = model.self_distance
    return sd is None or (cfg.self_distance and all(p == j - 1 for j, p in enumerate(sd.parents)))


def _im2col_index(in_shape: tuple[int, ...], out_sp: tuple[int, ...], stride: int) -> torch.Tensor:
    """(C * 27 + 1, prod(out_sp)) indices into a flattened (C, a, b, c) input with a zero and a one
    appended (indices C * a * b * c and that + 1) for a kernel-3, padding-1 convolution of the given
    stride: the padding gathers the zero, the last row the one (the bias's column of the weights)."""
    c, a, b, d = in_shape
    zero = c * a * b * d
    oa, ob, od = out_sp
    ia = np.arange(oa)[:, None, None] * stride
    ib = np.arange(ob)[None, :, None] * stride
    ic = np.arange(od)[None, None, :] * stride
    rows = []
    for ch in range(c):
        for ka in range(3):
            for kb in range(3):
                for kc in range(3):
                    pa, pb, pc = ia + ka - 1, ib + kb - 1, ic + kc - 1
                    ok = (pa >= 0) & (pa < a) & (pb >= 0) & (pb < b) & (pc >= 0) & (pc < d)
                    flat = ((ch * a + pa) * b + pb) * d + pc
                    rows.append(np.where(ok, flat, zero).reshape(-1))
    rows.append(np.full(oa * ob * od, zero + 1))
    return torch.as_tensor(np.stack(rows), dtype=torch.long)


def _upsample_index(coarse: tuple[int, ...], fine: tuple[int, ...]) -> torch.Tensor:
    """(prod(fine),) index of each fine cell's coarse cell under nearest x2 upsampling (cropped)."""
    i, j, k = np.meshgrid(*[np.arange(n) // 2 for n in fine], indexing="ij")
    return torch.as_tensor(((i * coarse[1] + j) * coarse[2] + k).reshape(-1), dtype=torch.long)


def _conv_weight(conv: nn.Conv3d) -> tuple[torch.Tensor, torch.Tensor]:
    w = conv.weight.detach()
    b = conv.bias
    assert b is not None
    return w.reshape(w.shape[0], -1).clone(), b.detach().reshape(-1, 1).clone()


def _linear(lin: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    assert isinstance(lin, nn.Linear)
    return lin.weight.detach().clone(), lin.bias.detach().clone()


class Batch1Graph(nn.Module):
    """The model's forward at batch 1: (voxels, prev_occ, proprio) -> (latent, occ_logits, v_body
    logit, v_tool logit) with shapes (1, L), (1, nx, ny, nz), (1,), (1,). Weights are copied (fixed)."""

    idx1: torch.Tensor
    idx2: torch.Tensor
    idx3: torch.Tensor
    zero1: torch.Tensor
    one: torch.Tensor
    neg_logit: torch.Tensor
    m_radii: torch.Tensor
    m_inner: torch.Tensor
    m_mask: torch.Tensor
    w1: torch.Tensor
    w2: torch.Tensor
    w3: torch.Tensor
    w_mlp0: torch.Tensor
    b_mlp0: torch.Tensor
    w_mlp1: torch.Tensor
    b_mlp1: torch.Tensor
    w_dec: torch.Tensor
    b_dec: torch.Tensor
    up_half: torch.Tensor
    up_full: torch.Tensor
    w_cell_coarse_t: torch.Tensor
    w_cell_x_t: torch.Tensor
    ones_half: torch.Tensor
    w_cell2: torch.Tensor
    b_cell2: torch.Tensor
    w_crit0: torch.Tensor
    b_crit0: torch.Tensor
    w_crit1: torch.Tensor
    b_crit1: torch.Tensor
    radii: torch.Tensor
    fk_basis: torch.Tensor
    ones_q: torch.Tensor
    eye4: torch.Tensor
    cap_frames: torch.Tensor
    cap_pts: torch.Tensor
    cap_len: torch.Tensor
    cap_r: torch.Tensor
    col_one: torch.Tensor
    col_zero: torch.Tensor
    T_joint_flange: torch.Tensor
    cells_h: torch.Tensor
    path_axes: torch.Tensor
    path_limits: torch.Tensor
    cell_zero: torch.Tensor
    near_R: torch.Tensor
    near_t: torch.Tensor
    far: torch.Tensor

    def __init__(self, model: PerceptionModel) -> None:
        super().__init__()
        if not supports(model):
            raise ValueError("Batch1Graph: this PerceptionModel variant is not supported; use its forward")
        m = model
        self.grid_shape = tuple(int(g) for g in m.grid_shape)
        self.half_shape = tuple(int(g) for g in m.half_shape)
        self.quarter_shape = tuple(int(g) for g in m.quarter_shape)
        self.n_cells = int(math.prod(self.grid_shape))
        self.proprio_dim = int(m.proprio_dim)
        self.with_values = False
        """Whether ``forward`` also returns the critics' sigmoids (six outputs instead of four)."""
        self.in_channels = int(m.in_channels)
        self.visibility = bool(getattr(m, "visibility", False))
        self.dec_channels = int(m.config.dec_channels)
        self.clip = float(m.config.self_distance_clip_m)
        c1, c2, _ = m.config.enc_channels
        g, h, q = self.grid_shape, self.half_shape, self.quarter_shape
        reg = self.register_buffer
        reg("idx1", _im2col_index((self.in_channels, *g), h, 2))
        reg("idx2", _im2col_index((c1, *h), q, 2))
        reg("idx3", _im2col_index((c2, *q), q, 1))
        reg("zero1", torch.zeros(1))
        reg("one", torch.ones(1))
        for k, conv in (("1", m.conv1), ("2", m.conv2), ("3", m.conv3)):
            w, b = _conv_weight(conv)
            reg("w" + k, torch.cat([w, b], 1))  # the bias is the im2col ones row's weight
        # first MLP layer with the proprio normalization folded in
        w0, b0 = _linear(m.mlp[0])
        nflat = w0.shape[1] - m.proprio_dim
        mean = m.proprio_mean.detach().double()
        std = m.proprio_std.detach().double()
        wp = w0[:, nflat:].double()
        w0f = w0.double().clone()
        w0f[:, nflat:] = wp / std
        reg("w_mlp0", w0f.float())
        reg("b_mlp0", (b0.double() - wp @ (mean / std)).float())
        w, b = _linear(m.mlp[2])
        reg("w_mlp1", w)
        reg("b_mlp1", b)
        w, b = _linear(m.dec)
        reg("w_dec", w)
        reg("b_dec", b)
        reg("up_half", _upsample_index(q, h))
        reg("up_full", _upsample_index(h, g))
        wc1 = m.cell1.weight.detach().reshape(m.cell1.out_channels, -1)
        nd = self.dec_channels + c1
        # the per-cell head in the (cells, hidden) layout: its upsampling gathers whole rows; its bias
        # is the weight of a ones row of the coarse features
        b_cell1 = m.cell1.bias.detach().reshape(1, -1)  # type: ignore[union-attr]
        reg("w_cell_coarse_t", torch.cat([wc1[:, :nd].t(), b_cell1]).contiguous())
        reg("w_cell_x_t", wc1[:, nd:].t().contiguous())
        reg("ones_half", torch.ones(1, math.prod(self.half_shape)))
        reg("w_cell2", m.cell2.weight.detach().reshape(-1).clone())
        reg("b_cell2", m.cell2.bias.detach().reshape(1).clone())  # type: ignore[union-attr]
        w, b = _linear(m.critic[0])
        reg("w_crit0", w)
        reg("b_crit0", b)
        w, b = _linear(m.critic[2])
        reg("w_crit1", w)
        reg("b_crit1", b)
        self.proximity = bool(getattr(m, "proximity", False))
        if self.proximity:
            reg("radii", m.proximity_radii.detach().reshape(-1, 1).clone())  # (R, 1) [m]
            reg("neg_logit", torch.tensor(-30.0))
        self.measured = bool(getattr(m, "measured", False))
        self.m_slice, self.n_measured = -1, 0
        if self.measured:
            pr_r = [float(r) for r in m.proximity_radii.reshape(-1)] if self.proximity else []
            me_r = [float(r) for r in m.measured_radii.reshape(-1)]
            self.n_measured = len(me_r)
            for i in range(len(pr_r) - len(me_r) + 1):
                if pr_r[i : i + len(me_r)] == me_r:
                    self.m_slice = i
                    break
            reg("m_radii", m.measured_radii.detach().reshape(-1, 1).clone())  # (R', 1) [m]
            reg("m_inner", torch.tensor(float(m.config.measured_inner_m)))
            reg("m_mask", m.measured_mask.detach().reshape(1, 1, -1).clone())
        self.motion = bool(getattr(m, "motion", False))
        if self.motion:
            c = m.config
            self.motion_clip, self.motion_lag = float(c.motion_clip_m), int(c.motion_lag_ticks)
        sd = m.self_distance
        self.has_self = sd is not None
        self.nq = int(sd.nq) if sd is not None else 0
        if sd is not None:
            # Rodrigues as one product: A_j = T_parent_j (I + sin q_j K_j + (1 - cos q_j) K_j^2)
            # = [1, sin q_j, 1 - cos q_j] @ [T_parent_j, T_parent_j K_j, T_parent_j K_j^2]
            tp = sd.T_parent_joint
            basis = torch.stack([tp, tp @ sd.K, tp @ sd.K2], dim=1)  # (nq, 3, 4, 4)
            reg("fk_basis", basis.reshape(sd.nq, 3, 16).contiguous())
            reg("ones_q", torch.ones(sd.nq))
            reg("eye4", sd.eye4.clone())
            reg("cap_frames", sd.cap_idx.clone())  # index into [base, joint 0, ..., joint nq-1]
            reg("cap_pts", sd.cap_pts.clone())
            reg("cap_len", sd.cap_len.reshape(-1, 1).clone())
            reg("cap_r", sd.cap_r.reshape(-1, 1).clone())
            reg("T_joint_flange", sd.T_joint_flange.clone())
            n_caps = int(sd.cap_len.shape[0])
            reg("col_one", torch.ones(n_caps, 1))
            reg("col_zero", torch.zeros(n_caps, 1))
            # homogeneous cell centres [x; y; z; 1; |p|^2] (5, M): |p - a|^2 and (p - a).w of every
            # capsule, and the cells in the tool box's frame, are each one product with them
            ct = sd.cells.t()
            reg(
                "cells_h",
                torch.cat([ct, torch.ones(1, ct.shape[1]), sd.cells_sq.reshape(1, -1)]).contiguous(),
            )
            # the self channel enters as d clipped to [0, clip]: its 1 / clip scales its weights instead
            cols = slice(2 * 27, 3 * 27)  # conv1's im2col rows of channel 2
            self.w1[:, cols] /= self.clip
            self.w_cell_x_t[2] /= self.clip
            self.flange_frame = int(sd.flange_joint) + 1
            self.size_start = int(sd.size_slice.start)
            self.offset_start = int(sd.offset_slice.start)
            self.n_caps = n_caps
        self.path_steps = 0
        """Poses of the critic's nominal path look-ahead (0: none)."""
        self.target_motion = False
        """Whether the path steers toward the target moved on along its velocity (an input then)."""
        self.target_start = 0
        n_rows = 2 * getattr(self, "n_caps", 0) + 3
        self.nominal_path: NominalPath | None = None
        if getattr(m, "path", False):
            path = m.nominal_path
            assert path is not None and sd is not None
            ik = path.ik
            self.path_steps = int(path.steps)
            self.path_clip = float(m.config.path_clip_m)
            self.target_start = JOINT_HISTORY * self.nq + 9  # build_proprio: p_target, then its 6D rotation
            self.path_ik = (
                ik.gain,
                ik.damping,
                ik.ee_speed,
                ik.ee_ang_speed,
                ik.joint_speed_fraction,
                ik.limit_margin,
                path.step_s,
            )
            """The nominal path's IK: gain, damping, EE speed, angular speed, joint-speed fraction,
            limit margin, step [s] (:class:`SelfKinematics` reads them)."""
            reg("path_axes", path.axes.clone())
            reg("path_limits", torch.stack([path.q_lower, path.q_upper, path.dq_max]).clone())
            reg("cell_zero", torch.zeros(1, dtype=torch.long))
            self.nominal_path = path  # the torch kinematics of the path (traced where warp is not used)
            self.target_motion = bool(getattr(m, "target_motion", False))
            self.geometry = sd
        self.near = bool(getattr(m, "near", False))
        """Whether the critic reads the near points (``config.critic_near_points``; an input then)."""
        if self.near:
            assert sd is not None
            reg("near_R", sd.T_base_world[:3, :3].t().clone())  # row vectors: p_base = p R^T + t
            reg("near_t", sd.T_base_world[:3, 3].clone())
            reg("far", torch.tensor(FAR_M))
            self.near_clip = float(m.config.path_clip_m)
        self.coefficients_len = (5 * n_rows + 3 + 5 * n_rows * self.path_steps) if self.has_self else 0
        """Length of :meth:`self_coefficients`'s vector: the self distance's, then the path poses'."""

    def self_coefficients(
        self, proprio: torch.Tensor, target_velocity: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(:attr:`coefficients_len`,) the self distance's kinematics from proprio (P,): a (2 C + 3, 5)
        matrix, row-major, whose product with the homogeneous cells [x; y; z; 1; |p|^2] gives every
        capsule's |p - a|^2 (rows [-2 a, |a|^2, 1], a = segment start), then every capsule's (p - a).w
        (rows [w, -a.w, 0], w = unit axis), then the cells in the tool box's frame (rows [R^T, -(R^T t
        + offset), 0]); then the box's half size (3,); then, with the path look-ahead, the same matrix
        at each pose of the nominal path (toward the target moved on along ``target_velocity`` (3,) or
        (1, 3) [m/s] where the model has ``path_target_motion``; None: a fixed target).
        :class:`~toolaware_core.perception.self_kinematics.SelfKinematics` computes the same in warp."""
        off = proprio[self.offset_start : self.offset_start + 3]
        half = proprio[self.size_start : self.size_start + 3] / 2
        out = [self._rows(proprio[: self.nq], off).reshape(-1), half]
        if self.nominal_path is not None:
            tv = target_velocity.reshape(1, 3) if target_velocity is not None and self.target_motion else None
            path_q = self.nominal_path(proprio[None], self.geometry, tv)[0]  # (K, nq)
            out += [self._rows(path_q[i], off).reshape(-1) for i in range(self.path_steps)]
        return torch.cat(out)

    def _rows(self, q: torch.Tensor, off: torch.Tensor) -> torch.Tensor:
        """The (2 C + 3, 5) matrix of :meth:`self_coefficients` at joints q (nq,), tool offset (3,)."""
        nq = self.nq
        coef = torch.stack([self.ones_q, torch.sin(q), 1 - torch.cos(q)], dim=1)  # (nq, 3)
        A = torch.bmm(coef[:, None, :], self.fk_basis).view(nq, 4, 4)
        Ts = [self.eye4]
        for j in range(nq):
            Ts.append(Ts[j] @ A[j])
        T_all = torch.stack(Ts)  # (nq + 1, 4, 4)
        aw = T_all.index_select(0, self.cap_frames) @ self.cap_pts  # (C, 4, 2)
        a, w = aw[:, :3, 0], aw[:, :3, 1]  # (C, 3)
        a2 = (a * a).sum(-1, keepdim=True)
        aw_dot = (a * w).sum(-1, keepdim=True)
        Tf = T_all[self.flange_frame] @ self.T_joint_flange
        Rt = Tf[:3, :3].t()
        return torch.cat(
            [
                torch.cat([-2 * a, a2, self.col_one], 1),
                torch.cat([w, -aw_dot, self.col_zero], 1),
                torch.cat([Rt, -(Rt @ Tf[:3, 3] + off)[:, None], self.col_zero[:3]], 1),
            ]
        )

    def self_distance(
        self, proprio: torch.Tensor, coefficients: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(M,), (M,) signed distances [m] of the voxel centres to the capsules and to the tool box;
        proprio (P,); ``coefficients``: :meth:`self_coefficients` computed outside (else here). The
        formulas of ``SelfDistance.parts`` (serial chain), on (C, M) tensors: with a = segment start,
        w = unit axis, |p - a|^2 = |p|^2 - 2 p.a + |a|^2 and s = (p - a).w come from one product
        with the homogeneous cells (the cells in the box frame too), t = clip(s, 0, L) and
        d^2 = |p - a|^2 - t (2 s - t)."""
        k = self.self_coefficients(proprio) if coefficients is None else coefficients
        return self._distances(
            k[: 5 * (2 * self.n_caps + 3)], k[5 * (2 * self.n_caps + 3) :][:3], self.cells_h
        )

    def _distances(
        self, rows: torch.Tensor, half: torch.Tensor, cells_h: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., L), (..., L): body and tool box distances of the cells ``cells_h`` (5, L) for the flat
        (K (2 C + 3) x 5,) rows of K poses (leading dimension K, none for K = 1) and half size (3,)."""
        nc = self.n_caps
        n_rows = 2 * nc + 3
        prod = torch.mm(rows.view(-1, 5), cells_h)
        if rows.numel() == 5 * n_rows:  # one pose: (2C + 3, L)
            ap2, sp, box = prod[:nc], prod[nc : 2 * nc], prod[2 * nc :]
            dim = 0
        else:  # (K, 2C + 3, L)
            prod = prod.view(-1, n_rows, cells_h.shape[1])
            ap2, sp, box = prod[:, :nc], prod[:, nc : 2 * nc], prod[:, 2 * nc :]
            dim = 1
        t = torch.minimum(sp.clamp_min(0.0), self.cap_len)
        d2 = torch.addcmul(ap2, t, torch.sub(t, sp, alpha=2))  # |p - a|^2 + t (t - 2 s)
        d_body = (d2.clamp_min(0.0).sqrt() - self.cap_r).amin(dim=dim)
        qd = box.abs() - half[:, None]  # |box frame| - half size
        out = qd.clamp_min(0)
        d_tool = (out * out).sum(dim).sqrt() + qd.amax(dim=dim).clamp_max(0)
        return d_body, d_tool

    def _path_features(
        self, k: torch.Tensor, occ: torch.Tensor, prev: torch.Tensor, keep: torch.Tensor
    ) -> torch.Tensor:
        """(4 K,) ``path_lookahead.path_clearances`` at batch 1: for this tick's predicted cells (logit
        > 0), then the memory's (> 0.5), both ``keep`` (M,) only, the body's and then the tool box's
        distance at each path pose to the nearest of them, clipped to [0, clip] and over clip. Only
        those cells (and cell 0, as the eager model) are measured."""
        now = (occ > 0) & keep
        mem = (prev > 0.5) & keep
        idx = torch.cat([torch.nonzero(now | mem).reshape(-1), self.cell_zero])  # (L,)
        n_self = 5 * (2 * self.n_caps + 3)
        half = k[n_self : n_self + 3]
        d_body, d_tool = self._distances(k[n_self + 3 :], half, self.cells_h.index_select(1, idx))  # (K, L)
        d_body, d_tool = d_body.reshape(self.path_steps, -1), d_tool.reshape(self.path_steps, -1)  # K = 1 too
        clip = self.path_clip
        out = []
        for cells in (now, mem):
            ok = cells.index_select(0, idx)
            for d in (d_body, d_tool):
                out.append(torch.where(ok, d, clip).amin(-1).clamp(0.0, clip) / clip)
        return torch.cat(out)

    def _near_features(self, k: torch.Tensor, near_points: torch.Tensor | None) -> torch.Tensor:
        """(2 (1 + K),) ``PerceptionModel.near_point_features`` at batch 1: the body's distance to the
        nearest of the points (1, P, 3) (world frame, rows of inf: none) at the current pose and at each
        path pose, then the tool box's, clipped and divided by the clip. The points are homogeneous
        columns measured by the rows of :meth:`self_coefficients` (a missing one sits at ``FAR_M``)."""
        n_p = 1 + self.path_steps
        if near_points is None or near_points.shape[1] == 0:
            return torch.ones(2 * n_p)
        p = near_points.reshape(-1, 3)
        ok = torch.isfinite(p).all(-1, keepdim=True)
        pb = torch.where(ok, torch.addmm(self.near_t, torch.where(ok, p, self.zero1), self.near_R), self.far)
        h = torch.cat([pb.t(), torch.ones(1, pb.shape[0]), (pb * pb).sum(-1)[None]])  # (5, P)
        n_self = 5 * (2 * self.n_caps + 3)
        half = k[n_self : n_self + 3]
        body, tool = self._distances(k[:n_self], half, h)  # (P,), (P,)
        body, tool = body.amin()[None], tool.amin()[None]
        if self.path_steps:
            pb_k, pt_k = self._distances(k[n_self + 3 :], half, h)  # (K, P) ((P,) for K = 1)
            body = torch.cat([body, pb_k.reshape(self.path_steps, -1).amin(-1)])
            tool = torch.cat([tool, pt_k.reshape(self.path_steps, -1).amin(-1)])
        return torch.cat([body, tool]).clamp(0.0, self.near_clip) / self.near_clip

    def forward(
        self,
        voxels: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        lagged_cells: torch.Tensor | None = None,
        self_coefficients: torch.Tensor | None = None,
        target_velocity: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, ...]:
        """voxels, prev_occ (1, nx, ny, nz), proprio (1, P) -> latent, occ_logits, v_body / v_tool logits
        (then V_body, V_tool with ``with_values``);
        ``lagged_cells`` (1, M), ``target_velocity`` (1, 3) and ``near_points`` (1, P', 3) as
        ``PerceptionModel.forward``;
        ``self_coefficients`` as :meth:`self_coefficients` of this proprio (and target velocity),
        computed outside (else in the graph, from ``target_velocity``)."""
        pr = proprio.reshape(-1)
        vf = voxels.reshape(-1)
        occ_in = vf.clamp_min(0.0)  # the observation grid's occupancy (UNSEEN -> 0)
        chans = [occ_in, prev_occ.reshape(-1)]
        d_body, d_tool = self.zero1, self.zero1
        k = self.zero1  # the kinematics' coefficients (a model with the path look-ahead has a self distance)
        d_min = self.zero1
        if self.has_self:
            k = (
                self.self_coefficients(pr, target_velocity)
                if self_coefficients is None
                else self_coefficients
            )
            d_body, d_tool = self.self_distance(pr, k)
            d_min = torch.minimum(d_body, d_tool)  # the self channel; reused by the measured shell
            chans.append(d_min.clamp(0.0, self.clip))  # 1 / clip is folded into w1 and w_cell_x_t
        chans += [self.zero1, self.one]
        xf = torch.cat(chans)  # (C * M + 2,): channels, then the zero the padding gathers and the one
        # im2col by index_select on the flat index (4x faster than advanced indexing with a 2-D index);
        # the last im2col row gathers the one, so each convolution is one mm with the bias in it
        i1, i2, i3 = self.idx1, self.idx2, self.idx3
        h1 = F.relu(torch.mm(self.w1, xf.index_select(0, i1.reshape(-1)).view(i1.shape)))
        h2in = (
            torch.cat([h1.reshape(-1), self.zero1, self.one]).index_select(0, i2.reshape(-1)).view(i2.shape)
        )
        h2 = F.relu(torch.mm(self.w2, h2in))
        h3in = (
            torch.cat([h2.reshape(-1), self.zero1, self.one]).index_select(0, i3.reshape(-1)).view(i3.shape)
        )
        h3 = F.relu(torch.mm(self.w3, h3in))
        z1 = F.elu(torch.addmv(self.b_mlp0, self.w_mlp0, torch.cat([h3.reshape(-1), pr])))
        z = torch.addmv(self.b_mlp1, self.w_mlp1, z1)
        d = F.elu(torch.addmv(self.b_dec, self.w_dec, z)).reshape(self.dec_channels, -1)
        coarse = torch.cat(
            [d.index_select(1, self.up_half), h1, self.ones_half], dim=0
        )  # (Cd + C1 + 1, M / 8)
        # the head's first layer on the coarse cells (bias included), then row-gathered to the full grid
        hc = torch.mm(coarse.t(), self.w_cell_coarse_t).index_select(0, self.up_full)  # (M, H)
        x = xf[: self.in_channels * self.n_cells].reshape(self.in_channels, -1)
        if self.visibility:  # the head's "seen this frame" row
            x = torch.cat([x, torch.heaviside(vf, self.one)[None]])  # 1 where vf >= 0
        g = torch.addmm(hc, x.t(), self.w_cell_x_t).relu_()  # (M, H)
        occ = torch.addmv(self.b_cell2, g, self.w_cell2).reshape(1, -1)  # (1, M)
        c_in = z
        if self.proximity:  # per radius: the largest occupancy probability near the body, the tool
            # sigmoid is monotonic: the max of the masked logits, then 2R sigmoids (not M); an empty
            # mask gives sigmoid(-30) ~ 1e-13 where the eager model gives 0
            d2 = torch.stack([d_body, d_tool]).unsqueeze(1)  # (2, 1, M)
            near = d2 < self.radii  # (2, R, M)
            f = torch.sigmoid(torch.where(near, occ, self.neg_logit).amax(-1)).reshape(-1)
            c_in = torch.cat([z, f])
            if self.measured:  # per radius: any input voxel (off fixtures) beyond inner and within r
                beyond = d_min > self.m_inner
                i = self.m_slice  # the measured radii are proximity radii i, i + 1, ...: one mask
                near_m = near[:, i : i + self.n_measured] if i >= 0 else d2 < self.m_radii  # (2, R', M)
                x_m = torch.where(beyond, occ_in * self.m_mask.view(-1), self.zero1)  # (M,)
                fm = torch.where(near_m, x_m, self.zero1).amax(-1).reshape(-1)
                c_in = torch.cat([c_in, fm])
                if self.path_steps:  # the nominal path's clearances (PerceptionModel.path_features)
                    keep = beyond & (self.m_mask.view(-1) > 0)
                    c_in = torch.cat(
                        [c_in, self._path_features(k, occ.reshape(-1), prev_occ.reshape(-1), keep)]
                    )
                if self.motion:  # motion.motion_features in fewer ops: both cell sets in one where
                    now = (occ > 0) & (self.m_mask[0] > 0)  # (1, M)
                    lag = now
                    if lagged_cells is not None:  # (trace time: FrozenPerception always passes one)
                        lag = torch.where(lagged_cells[:, :1] < 0, now, lagged_cells > 0.5)
                    cells = torch.cat([now, lag]) & beyond  # (2, M)
                    near = torch.where(cells[None], d2, self.motion_clip).amin(-1)  # (2 parts, 2 sets)
                    speed = (pr[: self.nq] - pr[self.nq : 2 * self.nq]).norm(dim=0, keepdim=True)
                    c_in = torch.cat(
                        [
                            c_in,
                            near.reshape(-1).clamp_max(self.motion_clip) / self.motion_clip,
                            speed * self.motion_lag,
                        ]
                    )
                if self.near:  # the near points at the current and the path poses
                    c_in = torch.cat([c_in, self._near_features(k, near_points)])
        v = torch.addmv(self.b_crit1, self.w_crit1, F.elu(torch.addmv(self.b_crit0, self.w_crit0, c_in)))
        out: tuple[torch.Tensor, ...] = (z[None], occ.reshape(1, *self.grid_shape), v[0:1], v[1:2])
        if self.with_values:  # V_body, V_tool too: one sigmoid here, not two outside
            s = torch.sigmoid(v)
            out = (*out, s[0:1], s[1:2])
        return out


class Batch1WithCoefficients(nn.Module):
    """A :class:`Batch1Graph` whose self-distance kinematics come in as an input: ``forward(voxels,
    prev_occ, proprio, lagged_cells, self_coefficients[, near_points])``, ``lagged_cells`` read only by a
    model with motion features (the others get any (1, M) tensor), so one traced signature serves both;
    ``near_points`` (1, P', 3) only for a model that reads them. Returns the graph's four outputs and
    V_body, V_tool (their sigmoids: one op in the graph, not two outside)."""

    def __init__(self, graph: Batch1Graph) -> None:
        super().__init__()
        self.graph = graph
        graph.with_values = True

    def forward(
        self,
        voxels: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        lagged_cells: torch.Tensor,
        self_coefficients: torch.Tensor,
        near_points: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, ...]:
        lag = lagged_cells if self.graph.motion else None
        return self.graph(voxels, prev_occ, proprio, lag, self_coefficients, None, near_points)  # type: ignore[no-any-return]
