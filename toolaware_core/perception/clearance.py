"""Perceived clearances: how far each robot capsule and the tool box are from what perception sees.

The evasion policy needs to know, per link, how close an obstacle is and whether it is closing in. The
latent vector carries that only implicitly; a one-off supervised test (docs/policy.md, session 8) found
that a network on the latent alone could not predict the teacher's evasive steps on held-out episodes,
while the same network given the true per-capsule clearances could. These features are the deployable
stand-in for those true clearances, computed from what the perception model already has:

- ``pred``: the distance from each capsule (and the tool box) to the nearest cell whose *predicted*
  occupancy (obstacles and fixtures, robot and tool removed) is above one half, this tick;
- ``memory``: the same for the previous tick's prediction (the memory the model was given), so the
  difference is how far the obstacles moved toward each link in one tick;
- ``measured``: the distance to the nearest occupied *input* voxel that lies farther than
  ``inner_m`` from body and tool box (so it cannot hold one of the robot's own points).

Each is clipped to ``[-clip_low_m, far_m]`` (``far_m``: nothing within reach). Distances are measured
from the voxel centres, so they are as coarse as the grid (5 cm cells on the default workcell).
"""

from __future__ import annotations

import torch

from toolaware_core.perception.self_geometry import SelfDistance

CLEARANCE_KINDS = ("pred", "memory", "measured")
"""The three sources of :func:`perceived_clearances`, in their order in the feature vector."""


def clearance_dim(num_capsules: int) -> int:
    """Length of the :func:`perceived_clearances` vector for a robot with ``num_capsules`` capsules."""
    return len(CLEARANCE_KINDS) * (num_capsules + 1)


def perceived_clearances(
    self_distance: SelfDistance,
    voxels: torch.Tensor,
    prev_occ: torch.Tensor,
    occ: torch.Tensor,
    proprio: torch.Tensor,
    inner_m: float = 0.055,
    far_m: float = 0.3,
    clip_low_m: float = 0.05,
) -> torch.Tensor:
    """(N, 3 (C + 1)) clearances [m]: per source (``CLEARANCE_KINDS``), the C capsules then the tool box.

    Args:
        self_distance: the perception model's :class:`SelfDistance` (voxel distances to capsules and tool).
        voxels: (N, nx, ny, nz) the input voxels of this tick (1 = a camera return).
        prev_occ: (N, nx, ny, nz) the memory given to the model (probabilities).
        occ: (N, nx, ny, nz) this tick's predicted occupancy (probabilities).
        proprio: (N, P) the proprio vector (joint positions and tool box are read from it).
        inner_m: measured cells closer than this to body or tool box are left out.
        far_m: value when no cell qualifies, and the upper clip [m].
        clip_low_m: lower clip (inside a capsule) [m].
    """
    n = voxels.shape[0]
    d_caps, d_tool = self_distance.capsule_parts(proprio)
    d = torch.cat([d_caps, d_tool[:, None]], dim=1)  # (N, C + 1, M)
    far = torch.full_like(d, far_m)
    feats = []
    for grid in (occ, prev_occ):
        hit = grid.reshape(n, 1, -1) > 0.5
        feats.append(torch.where(hit, d, far).amin(-1))
    d_self = torch.minimum(d_caps.amin(1), d_tool)[:, None]  # (N, 1, M)
    hit = (voxels.reshape(n, 1, -1) > 0.5) & (d_self > inner_m)
    feats.append(torch.where(hit, d, far).amin(-1))
    return torch.cat(feats, dim=-1).clamp(-clip_low_m, far_m)


__all__ = ["CLEARANCE_KINDS", "clearance_dim", "perceived_clearances"]
