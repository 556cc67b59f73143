"""The camera returns next to the robot that are not the robot: obstacle points inside the self-shell.

The perceived scene (:class:`~toolaware_core.policy.perceived_scene.PerceivedScene`) drops every cell
within 5.5 cm of the body or the tool box, because the robot's own returns fall there. An obstacle inside
that shell is not seen; 4 of the 7 guarded collisions traced in session 12 had the guard firing late or not
at all (docs/policy.md, sessions 12 and 13, which measures what these points change).

This module separates the points *before* voxelizing, with the robot model the runtime has anyway (the
capsules at the measured joint positions and the tool box), the way the convex-hull baseline removes the
robot (:mod:`toolaware_core.baselines.hull`):

* a return within ``capsule radius + robot_margin_m`` of a capsule, or inside the tool box grown by
  ``robot_margin_m``, is the robot's (sensor noise is about 1 cm at 2 m);
* a return within ``fixture_margin_m`` of a fixture is the fixture's (its exact geometry counts instead);
* of the rest, those within ``radius_m`` of the body or the tool box are candidates, and of the
  ``2 * count`` nearest candidates those with at least ``min_neighbours`` others within ``neighbour_m``
  are kept, the ``count`` nearest: a lone return is the camera's speckle (a random depth on 0.2 % of the
  rays). In the batched world every return kept without this check that was farther than 3 cm from any
  obstacle was speckle (901 of 42,701 kept on 32 envs x 30 frames; none with the speckle off; one-off
  count, session 13), and the perceived teacher, stopped by them next to the arm, reached no target.

The result is (N, count, 3), world frame; rows of non-finite values mean no point. Each kept point is an
obstacle surface point measured to about a centimetre, not a 5 cm cell: nothing is learned here, so the
points keep no occluded space (the perception model's memory does that beyond the shell).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.sdf_torch import box_sdf_local, prism_sdf, segment_point_distance

PAIR_CHUNK = 4_000_000
"""Point-capsule pairs per chunk of environments on a GPU (bounds peak memory on large batches)."""
PAIR_CHUNK_CPU = 1_000_000
"""The same on the CPU, where the chunk's passes are memory-bound: 200 envs x 4,871 returns on this
project's VM, one thread, took 308-431 ms in chunks of 4 M pairs, 189-282 ms of 1 M, 207-296 ms of
0.25 M (session 20)."""


@dataclass(frozen=True)
class NearPointsConfig:
    """Constants of :func:`near_obstacle_points`."""

    count: int = 64
    """Points kept per env (the nearest to the body or the tool box)."""
    robot_margin_m: float = 0.02
    """A return within a capsule's radius plus this of its segment, or inside the tool box grown by this,
    is the robot's [m]."""
    fixture_margin_m: float = 0.02
    """A return within this of a fixture is the fixture's [m]."""
    radius_m: float = 0.3
    """Only returns within this of the body or the tool box are kept [m]."""
    min_neighbours: int = 1
    """A kept return has at least this many other candidates within ``neighbour_m`` (0: no check)."""
    neighbour_m: float = 0.04
    """Neighbourhood of the speckle check [m] (the simulated cameras' rays are about 2 cm apart at 2 m)."""
    cloud_points_max: int = 20_000
    """At run time a larger cloud is first thinned to about this many points, every k-th (a 640 x 480
    depth image gives 300,000, about 2 mm apart at 2 m; the training world's cameras cast about 5,000
    rays a frame)."""

    def __post_init__(self) -> None:
        if int(self.count) != self.count or self.count < 1:
            raise ToolawareError(f"near points count: got {self.count}; allowed: an integer >= 1")
        if int(self.min_neighbours) != self.min_neighbours or self.min_neighbours < 0:
            raise ToolawareError(
                f"near points min_neighbours: got {self.min_neighbours}; allowed: an integer >= 0"
            )
        if int(self.cloud_points_max) != self.cloud_points_max or self.cloud_points_max < 1:
            raise ToolawareError(
                f"near points cloud_points_max: got {self.cloud_points_max}; allowed: an integer >= 1"
            )
        if not (math.isfinite(self.neighbour_m) and self.neighbour_m > 0):
            raise ToolawareError(f"near points neighbour_m: got {self.neighbour_m}; allowed: > 0 [m]")
        for name in ("robot_margin_m", "fixture_margin_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ToolawareError(f"near points {name}: got {v}; allowed: a distance >= 0 [m]")
        if not (math.isfinite(self.radius_m) and self.radius_m > self.robot_margin_m):
            raise ToolawareError(
                f"near points radius_m: got {self.radius_m}; allowed: > robot_margin_m ({self.robot_margin_m} m)"
            )


def robot_surface_distance(
    points: torch.Tensor,
    cap_a: torch.Tensor,
    cap_b: torch.Tensor,
    cap_r: torch.Tensor,
    T_world_ee: torch.Tensor,
    tool_size: torch.Tensor,
    tool_offset: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed distances (N, P) [m] of points (N, P, 3) to the nearest capsule surface (segments cap_a,
    cap_b (N, C, 3), radii cap_r (C,)) and to the tool box (edge lengths tool_size, centre tool_offset
    (N, 3) in the flange frame T_world_ee (N, 4, 4)); world frame."""
    body = (segment_point_distance(cap_a, cap_b, points) - cap_r[None, :, None]).amin(1)
    R, t = T_world_ee[:, :3, :3], T_world_ee[:, :3, 3]
    local = (points - t[:, None]) @ R - tool_offset[:, None]  # R^T (p - t), row vectors
    tool = box_sdf_local(local, tool_size[:, None] / 2)
    return body, tool


def crop_near(points: torch.Tensor, anchors: torch.Tensor, reach_m: float) -> torch.Tensor:
    """The points (1, P', 3) of one cloud (1, P, 3) inside the box around ``anchors`` (1, A, 3) grown by
    ``reach_m`` [m]: a cheap first cut of a camera-sized cloud. With the capsule ends and the tool box
    corners as anchors and the largest capsule radius plus ``radius_m`` as reach, no point that
    :func:`near_obstacle_points` keeps is cut. Non-finite points are dropped."""
    lo, hi = anchors[0].amin(0) - reach_m, anchors[0].amax(0) + reach_m
    p = points[0]
    keep = ((p >= lo) & (p <= hi)).all(-1)  # False for NaN
    return p[keep][None]


def near_obstacle_points(
    points: torch.Tensor,
    cap_a: torch.Tensor,
    cap_b: torch.Tensor,
    cap_r: torch.Tensor,
    T_world_ee: torch.Tensor,
    tool_size: torch.Tensor,
    tool_offset: torch.Tensor,
    fixtures: torch.Tensor,
    cfg: NearPointsConfig | None = None,
) -> torch.Tensor:
    """The obstacle returns next to the robot (module docstring): (N, count, 3) world frame [m], rows of
    inf where there are fewer. ``points`` (N, P, 3): one frame's returns (non-finite rows: no return);
    robot geometry as :func:`robot_surface_distance`; ``fixtures`` (F, PRISM_DIM) prisms."""
    cfg = cfg if cfg is not None else NearPointsConfig()
    N, P, _ = points.shape
    k = min(int(cfg.count), P)
    pool = min(2 * int(cfg.count), P) if cfg.min_neighbours else k
    out = torch.full((N, int(cfg.count), 3), float("inf"), dtype=points.dtype, device=points.device)
    if N == 0 or k == 0:
        return out
    pairs = PAIR_CHUNK_CPU if points.device.type == "cpu" else PAIR_CHUNK
    step = max(1, pairs // max(P * cap_a.shape[1], 1))
    for s in range(0, N, step):
        sl = slice(s, s + step)
        p = points[sl]
        finite = torch.isfinite(p).all(-1)
        p0 = torch.where(finite[..., None], p, torch.zeros_like(p))  # no inf through the distance maths
        body, tool = robot_surface_distance(
            p0, cap_a[sl], cap_b[sl], cap_r, T_world_ee[sl], tool_size[sl], tool_offset[sl]
        )
        keep = finite & (body > cfg.robot_margin_m) & (tool > cfg.robot_margin_m)
        if fixtures.shape[0]:
            keep &= prism_sdf(p0[:, :, None], fixtures[None, None]).amin(-1) > cfg.fixture_margin_m
        key = torch.minimum(body, tool)
        keep &= key < cfg.radius_m
        key = torch.where(keep, key, torch.full_like(key, float("inf")))
        near, idx = torch.topk(key, pool, dim=1, largest=False)  # ascending
        sel = torch.gather(p0, 1, idx[..., None].expand(-1, -1, 3))
        ok = torch.isfinite(near)
        if cfg.min_neighbours:
            close = (torch.cdist(sel, sel) < cfg.neighbour_m) & ok[:, None] & ok[:, :, None]
            ok &= (close.sum(-1) - 1) >= cfg.min_neighbours  # less the point itself
            order = torch.argsort((~ok).to(torch.int8), dim=1, stable=True)  # kept first, nearest first
            order = order[:, :k]
            sel, ok = torch.gather(sel, 1, order[..., None].expand(-1, -1, 3)), torch.gather(ok, 1, order)
        out[sl, : sel.shape[1]] = torch.where(ok[..., None], sel, torch.full_like(sel, float("inf")))
    return out


def reads_near_points(model: object) -> bool:
    """Whether a perception model's critic reads the near points (``PerceptionModel.near``): its world
    must keep them."""
    return bool(getattr(model, "near", False))


def require_near_points(model: object, near_points: torch.Tensor | None, how: str) -> None:
    """Refuse to run a perception model that reads the near points (``PerceptionModel.near``) on an
    observation without them (None, or no rows); ``how`` says how to get them."""
    if reads_near_points(model) and (near_points is None or near_points.shape[1] == 0):
        raise ToolawareError(
            f"the perception model reads the near points (critic_near_points); the world computes none: {how}"
        )


__all__ = [
    "NearPointsConfig",
    "crop_near",
    "near_obstacle_points",
    "reads_near_points",
    "require_near_points",
    "robot_surface_distance",
]
