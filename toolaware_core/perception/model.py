"""The perception encoder-decoder with occupancy memory and two safety-critic heads.

Inputs, every control tick (docs/interfaces.md):
    voxels   (N, nx, ny, nz) occupancy of the latest camera cloud in {0, 1} (robot and tool included);
    prev_occ (N, nx, ny, nz) the model's previous occupancy prediction, probabilities (the memory that
             keeps occluded space; zeros after a reset);
    proprio  (N, P) ``build_proprio`` vector (base frame).

Architecture (paper, Model Implementation): the grid channels [voxels, prev_occ, self distance] go
through three 3D conv layers (kernel 3, strides 2, 2, 1), are flattened and concatenated with the
normalized proprioception, and an MLP gives the latent z (N, L). The decoder maps z to a coarse
(quarter-resolution) feature grid, upsamples it to half resolution, joins the first conv layer's
features (skip connection), upsamples to
the full grid and a per-cell 1x1x1 head, which also sees the cell's own input channels, gives the
occupancy logits of obstacles and table (robot and tool removed, occluded space kept). A critic MLP maps z
to the logits of V_body and V_tool, the discounted probabilities of a future violation under the
nominal controller; V = sigmoid(logit) in [0, 1]. With ``config.critic_proximity`` the critic also gets,
per radius, the largest predicted occupancy among the cells near the body and near the tool box (the
tool critic must relate the tool box to the obstacles; from the latent alone it hardly did).

The optional self-distance channel (:class:`SelfDistance`) is each cell's distance to the robot's
capsules and the tool box, computed from the joint positions and tool box inside the proprioception;
it makes the removal of the robot's own body precise at a small cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from toolaware_core.perception.blocks import cpu_blocks
from toolaware_core.perception.config import PerceptionConfig, PerceptionConfigError
from toolaware_core.perception.features import proprio_dim
from toolaware_core.perception.motion import MOTION_FEATURES, NO_FRAME, motion_cells, motion_features
from toolaware_core.perception.path_lookahead import NominalPath, path_clearances
from toolaware_core.perception.self_geometry import SelfDistance

if TYPE_CHECKING:
    from toolaware_core.workcell.schema import Workcell


@dataclass(frozen=True)
class PerceptionOutput:
    """What the model gives per tick (N = batch)."""

    latent: torch.Tensor
    """(N, L) latent scene state (the policy's input)."""
    occ_logits: torch.Tensor
    """(N, nx, ny, nz) obstacle + table occupancy logits; sigmoid gives the next tick's memory."""
    v_body: torch.Tensor
    """(N,) body safety critic in [0, 1]."""
    v_tool: torch.Tensor
    """(N,) tool-region safety critic in [0, 1]."""
    v_body_logit: torch.Tensor
    """(N,) logit of v_body (for the BCE loss)."""
    v_tool_logit: torch.Tensor
    """(N,) logit of v_tool."""
    critic_input: torch.Tensor | None = None
    """(N, F) what the critic head read (latent and features; ``PerceptionModel.critic`` maps it to the
    two logits); None from a frozen copy. Critic-only training keeps it instead of the whole input."""

    def occupancy(self) -> torch.Tensor:
        """(N, nx, ny, nz) occupancy probabilities (feed back as ``prev_occ``)."""
        return torch.sigmoid(self.occ_logits)


def _cat_field(parts: list[Any]) -> Any:
    """The blocks' values of one :class:`PerceptionOutput` field joined along the batch (None stays)."""
    return None if parts[0] is None else torch.cat(parts)


def _down(n: int) -> int:
    """Size after a kernel-3, stride-2, padding-1 convolution."""
    return (n - 1) // 2 + 1


class PerceptionModel(nn.Module):
    """Encoder-decoder with occupancy memory and body / tool safety critics.

    Args:
        grid_shape: (nx, ny, nz) of the workspace grid.
        proprio_dim: length P of the proprio vector.
        latent_dim: size L of the latent (overrides ``config.latent_dim`` when given).
        config: architecture (default :class:`PerceptionConfig`).
        self_distance: voxel distance to body and tool from the proprio; required when
            ``config.self_distance`` is on (build with :meth:`from_workcell`).
    """

    proprio_mean: torch.Tensor
    proprio_std: torch.Tensor
    proximity_radii: torch.Tensor
    measured_radii: torch.Tensor
    measured_mask: torch.Tensor
    voxel_index_transform: torch.Tensor

    def __init__(
        self,
        grid_shape: tuple[int, int, int],
        proprio_dim: int,
        latent_dim: int | None = None,
        *,
        config: PerceptionConfig | None = None,
        self_distance: SelfDistance | None = None,
        measured_mask: torch.Tensor | None = None,
        nominal_path: NominalPath | None = None,
        voxel_index: torch.Tensor | None = None,
    ) -> None:
        super().__init__()
        cfg = config if config is not None else PerceptionConfig()
        if latent_dim is not None and latent_dim != cfg.latent_dim:
            from dataclasses import replace

            cfg = replace(cfg, latent_dim=int(latent_dim))
        if cfg.self_distance and self_distance is None:
            cfg = _replace_self(cfg, False)
        self.config = cfg
        self.grid_shape = tuple(int(g) for g in grid_shape)
        self.proprio_dim = int(proprio_dim)
        self.latent_dim = cfg.latent_dim
        self.self_distance = self_distance if cfg.self_distance else None
        self.in_channels = 3 if self.self_distance is not None else 2
        c1, c2, c3 = cfg.enc_channels
        self.conv1 = nn.Conv3d(self.in_channels, c1, 3, stride=2, padding=1)
        self.conv2 = nn.Conv3d(c1, c2, 3, stride=2, padding=1)
        self.conv3 = nn.Conv3d(c2, c3, 3, stride=1, padding=1)
        self.half_shape = tuple(_down(n) for n in self.grid_shape)
        self.quarter_shape = tuple(_down(n) for n in self.half_shape)
        flat = c3 * math.prod(self.quarter_shape)
        self.mlp = nn.Sequential(
            nn.Linear(flat + self.proprio_dim, cfg.mlp_hidden),
            nn.ELU(),
            nn.Linear(cfg.mlp_hidden, cfg.latent_dim),
        )
        self.dec = nn.Linear(cfg.latent_dim, cfg.dec_channels * math.prod(self.quarter_shape))
        self.visibility = cfg.visibility_input
        self.cell_channels = self.in_channels + (1 if self.visibility else 0)  # the cell's own inputs
        cell_in = cfg.dec_channels + c1 + self.cell_channels
        self.cell1 = nn.Conv3d(cell_in, cfg.cell_hidden, 1)
        self.cell2 = nn.Conv3d(cfg.cell_hidden, 1, 1)
        # Proximity features of the critic (config.critic_proximity): per radius, the largest predicted
        # occupancy among cells near the body and near the tool box.
        self.proximity = cfg.critic_proximity and self.self_distance is not None
        self.register_buffer(
            "proximity_radii",
            torch.tensor(cfg.proximity_radii_m, dtype=torch.float32)[None, :, None],
            persistent=False,
        )
        self.measured = self.proximity and cfg.critic_measured
        self.register_buffer(
            "measured_radii",
            torch.tensor(cfg.measured_radii_m, dtype=torch.float32)[None, :, None],
            persistent=False,
        )
        if self.measured:  # 1 = the cell counts for the measured features (0: next to a fixture)
            m = torch.ones(math.prod(self.grid_shape)) if measured_mask is None else measured_mask.reshape(-1)
            self.register_buffer("measured_mask", m.float().clone())
        self.motion = self.measured and cfg.critic_motion
        n_prox = 2 * len(cfg.proximity_radii_m) if self.proximity else 0
        n_prox += 2 * len(cfg.measured_radii_m) if self.measured else 0
        n_prox += MOTION_FEATURES if self.motion else 0
        self.path = self.measured and cfg.critic_path
        if self.path and nominal_path is None:
            raise PerceptionConfigError(
                "critic_path", True, "a model built with its nominal path (PerceptionModel.from_workcell)"
            )
        self.nominal_path = nominal_path if self.path else None
        self.target_motion = self.path and cfg.path_target_motion
        """Whether :meth:`forward` reads ``target_velocity`` (``config.path_target_motion``)."""
        n_prox += 4 * cfg.path_steps if self.path else 0
        self.near = self.measured and cfg.critic_near_points
        """Whether :meth:`forward` reads ``near_points`` (``config.critic_near_points``)."""
        self.near_memory = self.near and cfg.near_points_memory
        """Whether the caller feeds ``near_points`` from a :class:`~toolaware_core.perception.near_memory.
        NearPointMemory` (``config.near_points_memory``)."""
        vi = torch.eye(4) if voxel_index is None else voxel_index.to(torch.float32)
        # world point -> continuous grid index (floor = the voxel); not persistent: bundles keep their keys
        self.register_buffer("voxel_index_transform", vi.clone(), persistent=False)
        n_prox += 2 * (1 + (cfg.path_steps if self.path else 0)) if self.near else 0
        # one hidden layer shared by the two heads; output 0 = V_body logit, 1 = V_tool logit
        self.critic = nn.Sequential(
            nn.Linear(cfg.latent_dim + n_prox, cfg.critic_hidden), nn.ELU(), nn.Linear(cfg.critic_hidden, 2)
        )
        self.register_buffer("proprio_mean", torch.zeros(self.proprio_dim))
        self.register_buffer("proprio_std", torch.ones(self.proprio_dim))
        with torch.no_grad():
            _bias(self.cell2).fill_(math.log(cfg.occ_prior / (1 - cfg.occ_prior)))
            last = self.critic[-1]
            assert isinstance(last, nn.Linear)
            last.bias.fill_(-3.0)  # critics start near "safe" (V ~ 0.05)

    @classmethod
    def from_workcell(cls, wc: Workcell, config: PerceptionConfig | None = None) -> PerceptionModel:
        """The model for ``wc``'s grid and robot."""
        from toolaware_core.robot import load_chain

        cfg = config if config is not None else PerceptionConfig()
        chain = load_chain(wc)
        sd = SelfDistance.from_workcell(wc, chain) if cfg.self_distance else None
        mask = fixture_free_cells(wc) if cfg.critic_measured else None
        path = (
            NominalPath.from_workcell(wc, chain, cfg.path_steps, cfg.path_stride_ticks)
            if cfg.critic_path
            else None
        )
        return cls(
            wc.workspace.grid_shape,
            proprio_dim(chain.nq),
            config=cfg,
            self_distance=sd,
            measured_mask=mask,
            nominal_path=path,
            voxel_index=voxel_index_transform(wc),
        )

    def set_proprio_normalizer(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Fix the proprio normalization (mean, std: (P,)); std is floored at 1e-3."""
        self.proprio_mean.copy_(mean.to(self.proprio_mean))
        self.proprio_std.copy_(std.to(self.proprio_std).clamp_min(1e-3))

    def self_channel(self, proprio: torch.Tensor) -> torch.Tensor:
        """(N, nx, ny, nz) self-distance feature in [0, 1] (0 = inside body or tool)."""
        assert self.self_distance is not None
        return self._scaled(self.self_distance(proprio))

    def _scaled(self, d_self: torch.Tensor) -> torch.Tensor:
        """Self distance [m] clipped to [0, self_distance_clip_m] and scaled to [0, 1]."""
        clip = self.config.self_distance_clip_m
        return d_self.clamp(0.0, clip) / clip

    def forward(
        self,
        voxels: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        lagged_cells: torch.Tensor | None = None,
        target_velocity: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> PerceptionOutput:
        """One tick: voxels, prev_occ (N, nx, ny, nz), proprio (N, P) -> :class:`PerceptionOutput`.

        ``voxels`` is the observation grid (1 = a return, 0 = seen free, ``UNSEEN`` = -1 = not seen this
        frame; a plain 0 / 1 occupancy grid reads as "all seen"). The encoder and the measured features
        read its occupancy (clamped at 0); the per-cell head also reads "seen" when
        ``config.visibility_input`` is on.

        ``lagged_cells`` (N, M): the :meth:`motion_cells` of ``config.motion_lag_ticks`` ago
        (:class:`~toolaware_core.perception.motion.CellHistory`), read only by the motion features
        (``config.critic_motion``); None: no older frame (the lagged features copy the current ones).

        ``target_velocity`` (N, 3): the target flange position's velocity [m/s] (base frame;
        ``features.target_velocity``), read only by the path look-ahead with ``config.path_target_motion``;
        None: a fixed target.

        ``near_points`` (N, K, 3): the cloud's obstacle returns next to the robot, world frame [m] (rows
        of inf: no point; ``WorldObs.near_points``), read only with ``config.critic_near_points``; None:
        none.

        On the CPU a batch of more than ``CPU_BLOCK_ENVS`` envs runs in blocks of that many (the same
        function): the model's (N, C, M) passes are memory-bound, and a block's tensors stay in the
        cache (``perception/blocks.py``)."""
        blocks = cpu_blocks(voxels.shape[0], voxels.device)
        if blocks is not None:
            outs = [
                self._forward_block(
                    voxels[b],
                    prev_occ[b],
                    proprio[b],
                    None if lagged_cells is None else lagged_cells[b],
                    None if target_velocity is None else target_velocity[b],
                    None if near_points is None else near_points[b],
                )
                for b in blocks
            ]
            return PerceptionOutput(
                *(_cat_field([getattr(o, f.name) for o in outs]) for f in fields(outs[0]))
            )
        return self._forward_block(voxels, prev_occ, proprio, lagged_cells, target_velocity, near_points)

    def _forward_block(
        self,
        voxels: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        lagged_cells: torch.Tensor | None,
        target_velocity: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> PerceptionOutput:
        """:meth:`forward` on one block of envs."""
        n = voxels.shape[0]
        occ_in = voxels.clamp_min(0.0)
        chans = [occ_in, prev_occ]
        parts: tuple[torch.Tensor, torch.Tensor] | None = None
        if self.self_distance is not None:
            parts = self.self_distance.parts(proprio)
            chans.append(self._scaled(torch.minimum(parts[0], parts[1]).reshape(n, *self.grid_shape)))
        x = torch.stack(chans, dim=1)  # (N, C, nx, ny, nz)
        h1 = F.relu(self.conv1(x))
        h2 = F.relu(self.conv2(h1))
        h3 = F.relu(self.conv3(h2))
        p = (proprio - self.proprio_mean) / self.proprio_std
        z = self.mlp(torch.cat([h3.reshape(n, -1), p], dim=-1))
        # Decoder. The per-cell head sees [upsampled coarse features, the cell's own inputs]; its first
        # (linear) layer is applied to the coarse features before the nearest upsampling, which is the
        # same function at an eighth of the cost.
        d = F.elu(self.dec(z)).reshape(n, self.config.dec_channels, *self.quarter_shape)
        d = _upsample2(d, self.half_shape).reshape(n, self.config.dec_channels, -1)
        coarse = torch.cat([d, h1.reshape(n, h1.shape[1], -1)], dim=1)  # (N, Cd + C1, M/8)
        nd = coarse.shape[1]
        w = self.cell1.weight.reshape(self.cell1.out_channels, -1)
        hc = torch.matmul(w[:, :nd], coarse).reshape(n, -1, *self.half_shape)
        hf = _upsample2(hc, self.grid_shape)  # (N, H, nx, ny, nz)
        cell_x = x if not self.visibility else torch.cat([x, (voxels >= 0).to(x.dtype)[:, None]], dim=1)
        hx = torch.matmul(w[:, nd:], cell_x.reshape(n, self.cell_channels, -1)).reshape_as(hf)
        g = F.relu(hf + hx + _bias(self.cell1)[:, None, None, None])
        w2 = self.cell2.weight.reshape(1, -1)
        occ = torch.matmul(w2, g.reshape(n, g.shape[1], -1)).reshape(n, *self.grid_shape) + _bias(self.cell2)
        if self.proximity:
            assert parts is not None
            feats = [z, self.proximity_features(occ, parts[0], parts[1])]
            if self.measured:
                feats.append(self.measured_features(occ_in, parts[0], parts[1]))
            if self.motion:
                feats.append(self.motion_features(occ, lagged_cells, proprio, parts[0], parts[1]))
            path_q = None
            if self.path:
                tv = target_velocity if self.target_motion else None
                path_q = self.path_poses(proprio, tv)
                feats.append(self.path_features(occ, prev_occ, proprio, parts[0], parts[1], tv, path_q))
            if self.near:
                feats.append(self.near_point_features(proprio, near_points, path_q))
            c_in = torch.cat(feats, dim=-1)
        else:
            c_in = z
        v = self.critic(c_in)
        vb, vt = v[:, 0], v[:, 1]
        return PerceptionOutput(z, occ, torch.sigmoid(vb), torch.sigmoid(vt), vb, vt, c_in)

    def proximity_features(
        self, occ_logits: torch.Tensor, d_body: torch.Tensor, d_tool: torch.Tensor
    ) -> torch.Tensor:
        """(N, 2R) critic features: for each radius r_k, max over cells with d < r_k of the predicted
        occupancy (body first, then tool). The occupancy is detached: the critic loss does not shape
        the occupancy decoder through these features.

        Args:
            occ_logits: (N, nx, ny, nz) predicted occupancy logits of this tick.
            d_body, d_tool: (N, M) cell distances to the body capsules and to the tool box [m].
        """
        n = occ_logits.shape[0]
        p = torch.sigmoid(occ_logits.detach()).reshape(n, 1, -1)  # (N, 1, M)
        fb = (p * (d_body[:, None] < self.proximity_radii)).amax(-1)  # (N, R)
        ft = (p * (d_tool[:, None] < self.proximity_radii)).amax(-1)
        return torch.cat([fb, ft], dim=-1)

    def measured_features(
        self, voxels: torch.Tensor, d_body: torch.Tensor, d_tool: torch.Tensor
    ) -> torch.Tensor:
        """(N, 2R') critic features: for each radius r_k of ``measured_radii_m``, the largest input voxel
        value among the cells farther than ``measured_inner_m`` from both body and tool box (so none of
        their own points) and closer than r_k to the body (first R') or to the tool box (last R'),
        fixture cells left out (``measured_mask``: the table is always there and always near the base).

        Args:
            voxels: (N, nx, ny, nz) input voxels of this tick.
            d_body, d_tool: (N, M) cell distances to the body capsules and to the tool box [m].
        """
        n = voxels.shape[0]
        x = (voxels.detach().reshape(n, -1) * self.measured_mask)[:, None]  # (N, 1, M)
        out = (torch.minimum(d_body, d_tool) > self.config.measured_inner_m)[:, None]  # (N, 1, M)
        fb = (x * (out & (d_body[:, None] < self.measured_radii))).amax(-1)
        ft = (x * (out & (d_tool[:, None] < self.measured_radii))).amax(-1)
        return torch.cat([fb, ft], dim=-1)

    def path_features(
        self,
        occ_logits: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        d_body: torch.Tensor,
        d_tool: torch.Tensor,
        target_velocity: torch.Tensor | None = None,
        path_q: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(N, 4 K) critic features of the path look-ahead (:mod:`~toolaware_core.perception.path_lookahead`):
        the body's and the tool box's distance at each of the nominal IK's K path poses to the nearest
        cell predicted occupied this tick (occupancy logit > 0), then the same for the memory input
        (> 0.5), counting only cells beyond ``measured_inner_m`` of body and tool box now (their own
        points fall nearer) and off the fixtures. Computed without gradient (inputs of the critic only).

        Args:
            occ_logits: (N, nx, ny, nz) predicted occupancy logits of this tick.
            prev_occ: (N, nx, ny, nz) the memory input.
            proprio: (N, P).
            d_body, d_tool: (N, M) cell distances to the body capsules and to the tool box now [m].
            target_velocity: (N, 3) the target's velocity [m/s] (the path's target moves along it), or
                None (a fixed target).
            path_q: (N, K, nq) the path (:meth:`path_poses`), when computed already.
        """
        assert self.nominal_path is not None and self.self_distance is not None
        n = occ_logits.shape[0]
        with torch.no_grad():
            keep = (torch.minimum(d_body, d_tool) > self.config.measured_inner_m) & (self.measured_mask > 0)
            now = (occ_logits.reshape(n, -1) > 0) & keep
            mem = (prev_occ.reshape(n, -1) > 0.5) & keep
            if path_q is None:
                path_q = self.path_poses(proprio, target_velocity)
            return path_clearances(self.self_distance, proprio, path_q, [now, mem], self.config.path_clip_m)

    def path_poses(self, proprio: torch.Tensor, target_velocity: torch.Tensor | None = None) -> torch.Tensor:
        """(N, K, nq) the nominal path's joint positions (:class:`~toolaware_core.perception.path_lookahead.
        NominalPath`), without gradient."""
        assert self.nominal_path is not None and self.self_distance is not None
        with torch.no_grad():
            return self.nominal_path(proprio, self.self_distance, target_velocity)  # type: ignore[no-any-return]

    def near_point_features(
        self, proprio: torch.Tensor, near_points: torch.Tensor | None, path_q: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(N, 2 (1 + K)) critic features of the near points (``config.critic_near_points``): the body's
        distance to the nearest point at the current pose and at each of the K path poses (``path_q``,
        (N, K, nq); none: the current pose only), then the tool box's, clipped at ``path_clip_m`` and
        divided by it (1 = no point that near). Without gradient.

        Args:
            proprio: (N, P).
            near_points: (N, P', 3) world frame [m], rows of inf = no point; None or P' = 0: none.
            path_q: the path's joints, or None.
        """
        sd = self.self_distance
        assert sd is not None
        n = proprio.shape[0]
        k = 1 + (0 if path_q is None else path_q.shape[1])
        clip = self.config.path_clip_m
        if near_points is None or near_points.shape[1] == 0:
            return torch.ones(n, 2 * k, dtype=proprio.dtype, device=proprio.device)
        with torch.no_grad():
            q = proprio[:, None, : sd.nq]
            if path_q is not None:
                q = torch.cat([q, path_q.to(q.dtype)], dim=1)  # (N, k, nq)
            pk = torch.cat([q, proprio[:, None, sd.nq :].expand(n, k, proprio.shape[1] - sd.nq)], -1)
            pts = near_points.to(proprio.dtype).repeat_interleave(k, dim=0)  # (N k, P', 3)
            d_body, d_tool = sd.point_parts(pk.reshape(n * k, -1), pts)
            body = d_body.amin(-1).reshape(n, k)
            tool = d_tool.amin(-1).reshape(n, k)
            return torch.cat([body, tool], dim=-1).clamp(0.0, clip) / clip

    def motion_cells(self, occ_logits: torch.Tensor) -> torch.Tensor:
        """(N, M) bool: this tick's cells for :class:`~toolaware_core.perception.motion.CellHistory`
        (predicted occupied, off the fixtures)."""
        return motion_cells(occ_logits, self.measured_mask)

    def motion_features(
        self,
        occ_logits: torch.Tensor,
        lagged_cells: torch.Tensor | None,
        proprio: torch.Tensor,
        d_body: torch.Tensor,
        d_tool: torch.Tensor,
    ) -> torch.Tensor:
        """(N, 5) critic features of obstacle and arm motion (:func:`~toolaware_core.perception.motion.
        motion_features`)."""
        sd = self.self_distance
        assert sd is not None
        c = self.config
        return motion_features(
            self.motion_cells(occ_logits),
            lagged_cells,
            proprio.detach(),
            d_body.detach(),
            d_tool.detach(),
            nq=sd.nq,
            inner_m=c.measured_inner_m,
            clip_m=c.motion_clip_m,
            lag_ticks=c.motion_lag_ticks,
        )


def voxel_index_transform(wc: Workcell) -> torch.Tensor:
    """(4, 4) world point -> continuous voxel index (i, j, k) of ``wc``'s grid (floor gives the voxel):
    the workspace frame, shifted by half the box and scaled by 1 / resolution."""
    from toolaware_core.geometry.transforms import make_transform

    ws = wc.workspace
    T_ws_world = np.linalg.inv(make_transform(ws.pose.xyz, ws.pose.rpy))
    S = np.eye(4)
    S[:3, :3] /= ws.resolution
    S[:3, 3] = np.asarray(ws.size) / 2 / ws.resolution
    return torch.as_tensor(S @ T_ws_world, dtype=torch.float32)


def fixture_free_cells(wc: Workcell) -> torch.Tensor:
    """(nx, ny, nz) float mask: 1 where the voxel centre is more than half a voxel plus 1 cm from every
    fixture (so the table's own points never land in a counted cell), else 0."""
    from toolaware_core.geometry.sdf_torch import prism_sdf
    from toolaware_core.perception.self_geometry import voxel_centres_world
    from toolaware_core.world.scene import fixture_prisms

    shape = wc.workspace.grid_shape
    prisms, _ = fixture_prisms(wc.fixtures, torch.device("cpu"))
    if prisms.shape[0] == 0:
        return torch.ones(shape)
    c = torch.as_tensor(voxel_centres_world(wc), dtype=torch.float32).reshape(-1, 1, 3)
    d = prism_sdf(c, prisms[None]).amin(-1)
    return (d > wc.workspace.resolution / 2 + 0.01).float().reshape(shape)


def _bias(conv: nn.Conv3d) -> torch.Tensor:
    b = conv.bias
    assert b is not None
    return b


def _upsample2(h: torch.Tensor, size: tuple[int, ...]) -> torch.Tensor:
    """Nearest x2 upsampling of (N, C, a, b, c) cropped to ``size`` (one copy, no interpolation)."""
    n, c, a, b, d = h.shape
    up = h[:, :, :, None, :, None, :, None].expand(n, c, a, 2, b, 2, d, 2).reshape(n, c, 2 * a, 2 * b, 2 * d)
    if up.shape[2:] != tuple(size):
        up = up[:, :, : size[0], : size[1], : size[2]]
    return up


def _replace_self(cfg: PerceptionConfig, on: bool) -> PerceptionConfig:
    from dataclasses import replace

    return replace(cfg, self_distance=on)


class _TupleForward(nn.Module):
    def __init__(self, model: PerceptionModel) -> None:
        super().__init__()
        self.model = model

    def forward(
        self,
        voxels: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        lagged_cells: torch.Tensor | None = None,
        target_velocity: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        o = self.model(voxels, prev_occ, proprio, lagged_cells, target_velocity, near_points)
        return o.latent, o.occ_logits, o.v_body_logit, o.v_tool_logit


def near_rows(near_points: torch.Tensor | None, n: int, k: int) -> torch.Tensor:
    """(n, k, 3) near points for a frozen graph of k rows: the given rows (the nearest first; None: none),
    padded with rows of inf or cut to k."""
    out = torch.full((n, k, 3), float("inf"))
    if near_points is not None and near_points.shape[1] > 0:
        m = min(k, int(near_points.shape[1]))
        out[:, :m] = near_points[:, :m]
    return out


class FrozenPerception:
    """A traced and frozen (TorchScript) copy of a model for low-latency CPU inference.

    Same call and result as :class:`PerceptionModel` (``PerceptionOutput``; equal to float32
    rounding); inference only, weights fixed at creation. At batch 1 it freezes the model's batch-1
    graph (:class:`~toolaware_core.perception.batch1.Batch1Graph`: im2col convolutions, folded
    normalization, (C, M) self distance; about 2x faster than the traced forward), else, or with
    ``fast=False``, the traced forward (``graph`` says which). With the batch-1 graph the self
    distance's kinematics run in one warp launch
    (:class:`~toolaware_core.perception.self_kinematics.SelfKinematics`) when warp loads, unless
    ``warp_kinematics=False`` (``kinematics`` says which). The frozen graph runs in torch's Static
    Runtime where it builds (:mod:`~toolaware_core.perception.frozen_graph`; ``static_runtime=False``
    keeps the TorchScript interpreter; ``runtime`` says which). Calls are serialized by a lock.
    """

    NEAR_POINTS = 64
    """Rows of the near points a frozen model takes (``NearPointsConfig.count``'s default); a call's are
    padded with rows of inf or cut to it (the nearest come first)."""

    def __init__(
        self,
        model: PerceptionModel,
        batch: int = 1,
        fast: bool = True,
        warp_kinematics: bool | None = None,
        static_runtime: bool | None = None,
    ) -> None:
        import copy
        import threading

        from toolaware_core.perception import frozen_graph, self_kinematics
        from toolaware_core.perception.batch1 import Batch1Graph, Batch1WithCoefficients, supports

        m = copy.deepcopy(model).cpu().eval()
        g = m.grid_shape
        self.motion = bool(getattr(m, "motion", False))
        """Whether the model has motion features (then calls take ``lagged_cells``)."""
        self.target_motion = bool(getattr(m, "target_motion", False))
        """Whether the model's path look-ahead moves the target (then calls take ``target_velocity``)."""
        self.near = bool(getattr(m, "near", False))
        """Whether the model reads the near points (then calls take ``near_points``)."""
        ex: tuple[torch.Tensor, ...] = (
            torch.zeros(batch, *g),
            torch.zeros(batch, *g),
            torch.zeros(batch, m.proprio_dim),
        )
        if self.motion or self.target_motion or self.near:
            ex = (*ex, torch.full((batch, math.prod(g)), NO_FRAME))
        use_b1 = fast and batch == 1 and supports(m)
        warp_kin = (
            use_b1 and warp_kinematics is not False and (bool(warp_kinematics) or self_kinematics.available())
        )
        if (self.target_motion or self.near) and not warp_kin:
            use_b1 = False  # the batch-1 graph takes the target velocity and the near points in warp only
        self._extras = (self.target_motion or self.near) and not use_b1
        """The traced forward takes (lagged cells, target velocity, near points) after the proprio."""
        if self._extras:
            ex = (*ex, torch.zeros(batch, 3), torch.rand(batch, self.NEAR_POINTS, 3))
        module: nn.Module = Batch1Graph(m) if use_b1 else _TupleForward(m)
        self.graph = "batch1" if use_b1 else "traced_forward"
        """Which graph was frozen: ``batch1`` or ``traced_forward``."""
        self._kin: self_kinematics.SelfKinematics | None = None
        if isinstance(module, Batch1Graph) and module.has_self and warp_kinematics is not False:
            if warp_kin:
                self._kin = self_kinematics.SelfKinematics(module)
                if len(ex) == 3:
                    ex = (*ex, torch.zeros(1, math.prod(g)))  # an unused lagged-cells input
                ex = (*ex, self._kin(ex[2]).clone())
                if self.near:
                    ex = (*ex, torch.rand(1, self.NEAR_POINTS, 3))
                module = Batch1WithCoefficients(module)
        self.kinematics = "warp" if self._kin is not None else "torch"
        """Where the batch-1 self distance's kinematics run: ``warp`` (one launch) or ``torch``."""
        self._lock = threading.Lock()
        self._no_lag = torch.zeros(1, math.prod(g))
        self._fn = frozen_graph.freeze(module, ex, static_runtime)
        self.runtime = self._fn.runtime
        """Which runtime runs the frozen graph: ``static`` (torch's Static Runtime) or ``jit``."""
        self.grid_shape = m.grid_shape
        self.proprio_dim = m.proprio_dim
        self.latent_dim = m.latent_dim
        self.config = m.config
        self.measured_mask = m.measured_mask.clone() if m.measured else None
        self.near_memory = bool(getattr(m, "near_memory", False))
        """Whether the caller feeds the near points from a ``NearPointMemory``."""
        self.self_distance = m.self_distance
        """The model's self distance (eager; for the near-point memory and the guard)."""
        self.voxel_index_transform = m.voxel_index_transform.clone()

    def motion_cells(self, occ_logits: torch.Tensor) -> torch.Tensor:
        """As :meth:`PerceptionModel.motion_cells`."""
        assert self.measured_mask is not None
        return motion_cells(occ_logits, self.measured_mask)

    def __call__(
        self,
        voxels: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        lagged_cells: torch.Tensor | None = None,
        target_velocity: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> PerceptionOutput:
        """voxels, prev_occ (N, nx, ny, nz), proprio (N, P) on the CPU -> :class:`PerceptionOutput`;
        ``lagged_cells``, ``target_velocity`` and ``near_points`` as :meth:`PerceptionModel.forward` (read
        only with motion features, ``path_target_motion`` and ``critic_near_points``)."""
        if torch.is_grad_enabled():  # (a no_grad block costs ~20 us at batch 1: skipped where grad is off)
            with torch.no_grad():
                return self._infer(voxels, prev_occ, proprio, lagged_cells, target_velocity, near_points)
        return self._infer(voxels, prev_occ, proprio, lagged_cells, target_velocity, near_points)

    def _infer(
        self,
        voxels: torch.Tensor,
        prev_occ: torch.Tensor,
        proprio: torch.Tensor,
        lagged_cells: torch.Tensor | None,
        target_velocity: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> PerceptionOutput:
        lag = self._no_lag
        n = voxels.shape[0]
        if self.motion:
            lag = (
                torch.full((n, math.prod(self.grid_shape)), NO_FRAME)
                if lagged_cells is None
                else lagged_cells
            )
        tv = None
        if self.target_motion:
            tv = torch.zeros(n, 3) if target_velocity is None else target_velocity
        if self._kin is not None:
            args = (voxels, prev_occ, proprio, lag)
            if self.near:
                near = near_rows(near_points, 1, self.NEAR_POINTS)
                with self._lock:
                    z, occ, vb, vt, sb, st = self._fn(*args, self._kin(proprio, tv), near)
                return PerceptionOutput(z, occ, sb, st, vb, vt)
            with self._lock:
                z, occ, vb, vt, sb, st = self._fn(*args, self._kin(proprio, tv))
            return PerceptionOutput(z, occ, sb, st, vb, vt)
        if self._extras:
            if not self.motion:
                lag = torch.zeros(n, math.prod(self.grid_shape))  # unused by the model
            tv = torch.zeros(n, 3) if tv is None else tv
            z, occ, vb, vt = self._fn(
                voxels, prev_occ, proprio, lag, tv, near_rows(near_points, n, self.NEAR_POINTS)
            )
        elif self.motion:
            z, occ, vb, vt = self._fn(voxels, prev_occ, proprio, lag)
        else:
            z, occ, vb, vt = self._fn(voxels, prev_occ, proprio)
        return PerceptionOutput(z, occ, torch.sigmoid(vb), torch.sigmoid(vt), vb, vt)
