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

:class:`ClosingSpeed` turns a ``pred`` / ``memory`` pair (:func:`shelled_clearances`: the cells beyond
the self-shell only) into a closing-speed estimate per capsule and tool box: each tick's ``memory -
pred`` (both measured from the current pose, so the arm's own motion does not count) clipped to one
cell and averaged over ``tau_s``, as the perceived teacher's scene does
(:class:`toolaware_core.policy.perceived_scene.PerceivedScene`). One tick's difference is as coarse as
a cell (a cell appearing reads as 5 cm in 20 ms); the average is what a steady approach looks like.
"""

from __future__ import annotations

import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.perception.blocks import cpu_blocks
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
    parts: tuple[torch.Tensor, torch.Tensor] | None = None,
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
        parts: :func:`part_distances` of ``proprio`` when the caller has them (None: computed here).
    """
    n = voxels.shape[0]
    d, d_self = part_distances(self_distance, proprio) if parts is None else parts
    feats = [_nearest(d, grid.reshape(n, 1, -1) > 0.5, far_m) for grid in (occ, prev_occ)]
    feats.append(_nearest(d, (voxels.reshape(n, 1, -1) > 0.5) & (d_self > inner_m), far_m))
    return torch.cat(feats, dim=-1).clamp(-clip_low_m, far_m)


def part_distances(self_distance: SelfDistance, proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each voxel centre's distance to the capsules and the tool box, (N, C + 1, M) [m], and to the
    nearest of them, (N, 1, M): what :func:`perceived_clearances` and :func:`shelled_clearances` share."""
    d_caps, d_tool = self_distance.capsule_parts(proprio)
    d = torch.cat([d_caps, d_tool[:, None]], dim=1)
    return d, torch.minimum(d_caps.amin(1), d_tool)[:, None]


def clearance_inputs(
    self_distance: SelfDistance,
    voxels: torch.Tensor,
    prev_occ: torch.Tensor,
    occ: torch.Tensor,
    proprio: torch.Tensor,
    clearance: bool,
    shelled: bool,
) -> tuple[torch.Tensor | None, tuple[torch.Tensor, torch.Tensor] | None]:
    """What the policy's optional inputs read from one tick's grids: :func:`perceived_clearances` (when
    ``clearance``) and the :func:`shelled_clearances` pair (when ``shelled``), from one
    :func:`part_distances` of ``proprio``; on the CPU in env blocks (``perception/blocks.py``).
    Arguments as :func:`perceived_clearances`; defaults for the distances."""
    blocks = cpu_blocks(proprio.shape[0], proprio.device) or [slice(None)]
    clr: list[torch.Tensor] = []
    pred: list[torch.Tensor] = []
    mem: list[torch.Tensor] = []
    for b in blocks:
        parts = part_distances(self_distance, proprio[b])  # shared by both features
        if clearance:
            clr.append(
                perceived_clearances(self_distance, voxels[b], prev_occ[b], occ[b], proprio[b], parts=parts)
            )
        if shelled:
            p, m = shelled_clearances(self_distance, prev_occ[b], occ[b], proprio[b], parts=parts)
            pred.append(p)
            mem.append(m)
    return (torch.cat(clr) if clearance else None), ((torch.cat(pred), torch.cat(mem)) if shelled else None)


def _nearest(d: torch.Tensor, hit: torch.Tensor, far_m: float) -> torch.Tensor:
    """(N, C + 1) the smallest of the distances d (N, C + 1, M) over the cells where hit (N, 1, M)."""
    return torch.where(hit, d, torch.full_like(d, far_m)).amin(-1)


def shelled_clearances(
    self_distance: SelfDistance,
    prev_occ: torch.Tensor,
    occ: torch.Tensor,
    proprio: torch.Tensor,
    shell_m: float = 0.055,
    far_m: float = 0.3,
    clip_low_m: float = 0.05,
    parts: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``pred`` and ``memory`` clearances (each (N, C + 1) [m]) to the predicted cells farther than
    ``shell_m`` from body and tool box now, the input of :class:`ClosingSpeed`.

    The decoder's false positives hug the robot and move with it; measured from the current pose, such
    a cell trailing the arm was nearer a tick ago than now, and would read as an obstacle closing in.
    The perceived teacher's scene leaves the same shell out. Arguments as :func:`perceived_clearances`.
    """
    n = occ.shape[0]
    d, d_self = part_distances(self_distance, proprio) if parts is None else parts
    outside = d_self > shell_m  # (N, 1, M)
    pred, memory = (
        _nearest(d, (grid.reshape(n, 1, -1) > 0.5) & outside, far_m).clamp(-clip_low_m, far_m)
        for grid in (occ, prev_occ)
    )
    return pred, memory


class ClosingSpeed:
    """Per env, the averaged closing speed of the perceived obstacles toward each capsule and the tool
    box [m/s] (module docstring), from each tick's :func:`shelled_clearances` pair.

    Args:
        num_envs: N.
        num_parts: C + 1 (the capsules and the tool box).
        res_m: grid resolution; one tick's change is clipped to +-res_m [m].
        dt: control period [s].
        tau_s: averaging time [s] (an exponential average with weight min(1, dt / tau_s) per tick).
        device: where the state lives.
    """

    def __init__(
        self,
        num_envs: int,
        num_parts: int,
        res_m: float,
        dt: float,
        tau_s: float = 0.5,
        device: torch.device | str = "cpu",
    ) -> None:
        for name, v in (("res_m", res_m), ("dt", dt), ("tau_s", tau_s)):
            if not v > 0:
                raise ToolawareError(f"closing speed {name}: got {v}; allowed: > 0")
        self.num_parts = int(num_parts)
        self.res_m, self.dt, self.tau_s = float(res_m), float(dt), float(tau_s)
        self.alpha = min(1.0, self.dt / self.tau_s)
        self.speed = torch.zeros(num_envs, self.num_parts, device=device)
        """(N, C + 1) the current estimate [m/s] (> 0: closing in)."""
        self._fresh = torch.ones(num_envs, dtype=torch.bool, device=device)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Restart the envs where mask (N,) is true (all when None): speed 0, and their next update only
        sets the reference (an episode's first memory is empty, not a far obstacle). New tensors, not
        in-place writes: an :meth:`update` under ``torch.inference_mode`` leaves inference tensors, which
        may not be written outside it (the runtime controller resets between its ticks)."""
        if mask is None:
            self.speed = torch.zeros_like(self.speed)
            self._fresh = torch.ones_like(self._fresh)
        else:
            self.speed = torch.where(mask[:, None], torch.zeros_like(self.speed), self.speed)
            self._fresh = self._fresh | mask

    def update(self, pred: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """Fold one tick's clearances to this tick's cells and to the memory's (each (N, C + 1), measured
        from the current pose: :func:`shelled_clearances`) in; the estimate (N, C + 1) [m/s]."""
        c = self.num_parts
        if pred.shape[-1] != c or memory.shape != pred.shape:
            raise ToolawareError(
                f"closing speed: got clearances of shapes {tuple(pred.shape)} and {tuple(memory.shape)}; "
                f"allowed: two of (N, {c})"
            )
        change = (memory - pred).clamp(-self.res_m, self.res_m) / self.dt
        change = torch.where(self._fresh[:, None], torch.zeros_like(change), change)
        self.speed = (1.0 - self.alpha) * self.speed + self.alpha * change
        self._fresh = torch.zeros_like(self._fresh)
        return self.speed


__all__ = [
    "CLEARANCE_KINDS",
    "ClosingSpeed",
    "clearance_dim",
    "clearance_inputs",
    "part_distances",
    "perceived_clearances",
    "shelled_clearances",
]
