"""A learned, pose-conditioned signed distance field (after Liu et al. 2022, ReDSDF), and its field.

The network answers d(x | cloud, q): the signed distance [m] from a world point x to the nearest
obstacle, given the camera's occupancy grid (robot, tool and table included, as the camera sees
them) and the robot's joint configuration q, the pose condition that lets it discount the robot's
own voxels. Architecture: a 3D-conv encoder of the grid, concatenated with (sin q, cos q), gives a
scene code z; a small MLP decodes d from (z, positional encoding of x). As in ReDSDF, training
regularizes the field to behave like a distance away from the surfaces (an eikonal term
|grad_x d| = 1) on top of the L1 loss on clamped labels.

At run time :class:`LearnedSdfField` encodes each new cloud once, evaluates the decoder on a
:class:`~toolaware_core.baselines.grid_sdf.GridSDF` over the workspace and answers queries by
interpolation; the table comes from the workcell exactly, as for every baseline.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from toolaware_core.baselines.field import PerceptionInput, fixture_primitives
from toolaware_core.baselines.grid_sdf import GridSDF, GridSpec
from toolaware_core.baselines.shapes import CachedUnion
from toolaware_core.errors import BundleError
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.perception.voxelizer import VoxelGridSpec, voxelize_numpy
from toolaware_core.robot.chain import KinematicChain
from toolaware_core.workcell.io import workcell_hash
from toolaware_core.workcell.schema import Workcell


@dataclass(frozen=True)
class LsdfConfig:
    """Network sizes."""

    latent: int = 128
    """Scene code size."""
    hidden: int = 96
    """Decoder width."""
    frequencies: int = 4
    """Positional-encoding frequencies of x."""
    clamp_min: float = -0.05
    """Labels and outputs are compared clamped to [clamp_min, clamp_max] [m]."""
    clamp_max: float = 0.3
    """Upper clamp [m] (beyond every planner's influence distance)."""


class LsdfNet(nn.Module):
    """d(x | voxels, q).

    Args:
        grid_shape: (nx, ny, nz) of the workspace grid.
        nq: joints.
        T_world_workspace: (4, 4) workspace pose; size: its edge lengths [m] (normalize x).
        cfg: sizes.
    """

    def __init__(
        self, grid_shape: tuple[int, int, int], nq: int, T_world_workspace: np.ndarray, size: tuple[float, float, float],
        cfg: LsdfConfig | None = None,
    ) -> None:  # fmt: skip
        super().__init__()
        self.cfg = cfg or LsdfConfig()
        c = self.cfg
        self.grid_shape, self.nq = tuple(grid_shape), nq
        self.enc = nn.Sequential(
            nn.Conv3d(1, 16, 3, padding=1), nn.ReLU(),
            nn.Conv3d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv3d(32, 32, 3, stride=2, padding=1), nn.ReLU(),
        )  # fmt: skip
        with torch.no_grad():
            n_flat = int(self.enc(torch.zeros(1, 1, *grid_shape)).numel())
        self.code = nn.Sequential(
            nn.Linear(n_flat + 2 * nq, c.latent), nn.ReLU(), nn.Linear(c.latent, c.latent)
        )
        n_pe = 3 + 6 * c.frequencies
        self.dec_z = nn.Linear(c.latent, c.hidden)
        self.dec_x = nn.Linear(n_pe, c.hidden, bias=False)
        self.dec = nn.Sequential(nn.ReLU(), nn.Linear(c.hidden, c.hidden), nn.ReLU(), nn.Linear(c.hidden, 1))
        T = torch.as_tensor(T_world_workspace, dtype=torch.float32)
        self.register_buffer("R_ws", T[:3, :3].clone())
        self.register_buffer("t_ws", T[:3, 3].clone())
        self.register_buffer("half_size", torch.as_tensor(size, dtype=torch.float32) / 2)

    def encode(self, voxels: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """Scene codes (B, latent) from voxels (B, nx, ny, nz) and q (B, nq)."""
        h = self.enc(voxels[:, None]).flatten(1)
        return self.code(torch.cat([h, torch.sin(q), torch.cos(q)], dim=-1))  # type: ignore[no-any-return]

    def _pe(self, x_world: torch.Tensor) -> torch.Tensor:
        t_ws, R_ws, half = self.t_ws, self.R_ws, self.half_size
        assert (
            isinstance(t_ws, torch.Tensor)
            and isinstance(R_ws, torch.Tensor)
            and isinstance(half, torch.Tensor)
        )
        u = ((x_world - t_ws) @ R_ws) / half  # workspace frame, about [-1, 1]
        feats = [u]
        for k in range(self.cfg.frequencies):
            feats += [torch.sin((2**k) * math.pi * u / 2), torch.cos((2**k) * math.pi * u / 2)]
        return torch.cat(feats, dim=-1)

    def decode(self, z: torch.Tensor, x_world: torch.Tensor) -> torch.Tensor:
        """Distances (B, Q) at world points x (B, Q, 3) for codes z (B, latent)."""
        h = self.dec_z(z)[:, None, :] + self.dec_x(self._pe(x_world))
        return self.dec(h)[..., 0]  # type: ignore[no-any-return]

    def forward(self, voxels: torch.Tensor, q: torch.Tensor, x_world: torch.Tensor) -> torch.Tensor:
        """Distances (B, Q)."""
        return self.decode(self.encode(voxels, q), x_world)


def lsdf_loss(
    net: LsdfNet, batch: dict[str, torch.Tensor], eikonal_weight: float = 0.05
) -> tuple[torch.Tensor, dict[str, float]]:
    """L1 on clamped labels + eikonal regularization away from the surfaces (ReDSDF-style)."""
    c = net.cfg
    x = batch["queries"].clone().requires_grad_(True)
    d = net(batch["voxels"], batch["q"], x)
    target = batch["sdf"].clamp(c.clamp_min, c.clamp_max)
    l1 = (d.clamp(c.clamp_min, c.clamp_max) - target).abs().mean()
    (g,) = torch.autograd.grad(d.sum(), x, create_graph=True)
    band = (batch["sdf"] > 0.02) & (batch["sdf"] < c.clamp_max)
    eik = ((g.norm(dim=-1) - 1) ** 2)[band].mean() if bool(band.any()) else torch.zeros(())
    loss = l1 + eikonal_weight * eik
    return loss, {"l1": float(l1.detach()), "eikonal": float(eik.detach())}


def save_lsdf(path: Path, net: LsdfNet, workcell: Workcell, metrics: dict[str, Any], command: str) -> None:
    """Weights, sizes, the workcell hash, metrics and the command, in one file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "kind": "lsdf",
            "state_dict": net.state_dict(),
            "config": asdict(net.cfg),
            "grid_shape": list(net.grid_shape),
            "nq": net.nq,
            "workcell_hash": workcell_hash(workcell),
            "metrics": metrics,
            "command": command,
        },
        path,
    )


def load_lsdf(path: Path, workcell: Workcell) -> tuple[LsdfNet, dict[str, Any]]:
    """The network of ``path``; BundleError if missing or made for another workcell."""
    if not path.is_file():
        raise BundleError(
            f"learned-SDF weights {str(path)!r} not found: train them with 'toolaware train lsdf --out {path}'"
        )
    d = torch.load(path, map_location="cpu", weights_only=False)
    h = workcell_hash(workcell)
    if d.get("workcell_hash") != h:
        raise BundleError(
            f"learned SDF {str(path)!r} was trained for workcell hash {d.get('workcell_hash')}, not {h}"
        )
    ws = workcell.workspace
    net = LsdfNet(tuple(d["grid_shape"]), int(d["nq"]), make_transform(ws.pose.xyz, ws.pose.rpy), tuple(ws.size),  # type: ignore[arg-type]
                  LsdfConfig(**d["config"]))  # fmt: skip
    net.load_state_dict(d["state_dict"])
    net.eval()
    return net, d


class LearnedSdfField:
    """The paper's "Learned SDF" perception: the network on each new cloud, sampled on a grid."""

    name = "lsdf"

    def __init__(
        self, workcell: Workcell, chain: KinematicChain, net: LsdfNet, grid_res: float = 0.04
    ) -> None:
        self.workcell, self.chain, self.net = workcell, chain, net
        self.spec = VoxelGridSpec.from_workcell(workcell)
        self.grid_spec = GridSpec.around_workspace(workcell, margin=0.15, resolution=grid_res)
        self._pts = torch.as_tensor(self.grid_spec.points().reshape(1, -1, 3), dtype=torch.float32)
        self.fixtures = fixture_primitives(workcell)
        self._fixture_sdf = CachedUnion(self.fixtures)
        self.grid: GridSDF | None = None
        self._last_stamp: float | None = None

    @staticmethod
    def load(workcell: Workcell, chain: KinematicChain, path: str | Path | None = None) -> LearnedSdfField:
        """From ``path`` (default ``models/lsdf_<workcell source stem>.pt``)."""
        if path is None:
            from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH, REPO_ROOT

            path = REPO_ROOT / "models" / f"lsdf_{DEFAULT_WORKCELL_PATH.stem}.pt"
        net, _ = load_lsdf(Path(path), workcell)
        return LearnedSdfField(workcell, chain, net)

    def reset(self) -> None:
        """Forget the last field."""
        self.grid, self._last_stamp = None, None

    @torch.no_grad()
    def update(self, inp: PerceptionInput) -> None:
        """Encode a new cloud (a repeated stamp keeps the current field)."""
        if inp.points is None or inp.stamp == self._last_stamp:
            return
        self._last_stamp = inp.stamp
        vox = torch.as_tensor(voxelize_numpy(inp.points, self.spec))[None]
        q = torch.as_tensor(np.asarray(inp.q, np.float32))[None]
        z = self.net.encode(vox, q)
        vals = self.net.decode(z, self._pts)[0].reshape(self.grid_spec.shape)
        self.grid = GridSDF(self.grid_spec, vals)

    def distance(self, p_world: torch.Tensor) -> torch.Tensor:
        """Learned distance to obstacles (interpolated) and exact distance to fixtures [m]."""
        d = self._fixture_sdf(p_world)
        if self.grid is not None:
            d = torch.minimum(d, self.grid(p_world))
        return d
