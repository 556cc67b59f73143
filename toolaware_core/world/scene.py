"""Per-episode scene sampling: tool regions with random tool geometry, and 2.5D obstacles.

Everything is drawn with a ``torch.Generator`` on the world's device, so a seed gives the same scene
on CPU every time. Shapes: N environments, K obstacle slots (``workcell.obstacles.count_max``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from toolaware_core.errors import WorkcellError
from toolaware_core.geometry.sdf_torch import PRISM_DIM
from toolaware_core.workcell.schema import FixtureConfig, Workcell

TOOL_PARTS = ("body", "finger_a", "finger_b", "camera")
"""The tool's box parts (flange frame, axis aligned): a mount body, two fingers, a camera body."""
TOOL_CABLE_SEGMENTS = 3
"""Capsule segments of the cable loop."""


def uniform(gen: torch.Generator, lo: torch.Tensor, hi: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """Uniform samples in [lo, hi) (broadcast to ``shape``) drawn from ``gen``."""
    u = torch.rand(shape, generator=gen, device=lo.device, dtype=lo.dtype)
    return lo + (hi - lo) * u


@dataclass
class ToolSample:
    """Tool regions and the tool geometry inside them, flange frame [m].

    Attributes:
        size: (N, 3) tool box edge lengths.
        offset: (N, 3) tool box centre (the box starts at the flange plus the drawn offset).
        part_centre: (N, 4, 3) centres of the box parts (:data:`TOOL_PARTS`).
        part_half: (N, 4, 3) half extents of the box parts.
        part_active: (N, 4) bool, whether each part exists (the camera body is optional).
        cable_p0, cable_p1: (N, 3, 3) cable loop segments.
        cable_radius: (N, 3) cable radius.
        cable_active: (N, 3) bool, whether the cable loop exists.
    """

    size: torch.Tensor
    offset: torch.Tensor
    part_centre: torch.Tensor
    part_half: torch.Tensor
    part_active: torch.Tensor
    cable_p0: torch.Tensor
    cable_p1: torch.Tensor
    cable_radius: torch.Tensor
    cable_active: torch.Tensor

    def corners(self) -> torch.Tensor:
        """(N, 8, 3) corners of the tool box, flange frame [m]."""
        signs = torch.tensor(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
            dtype=self.size.dtype,
            device=self.size.device,
        )
        return self.offset[:, None, :] + signs[None] * self.size[:, None, :] / 2


def sample_tools(wc: Workcell, n: int, gen: torch.Generator, device: torch.device) -> ToolSample:
    """Draw N tool boxes from ``wc.tool`` ranges and random tool geometry inside each."""
    f = torch.float32
    tr = wc.tool
    t = lambda v: torch.tensor(v, dtype=f, device=device)  # noqa: E731
    size = uniform(gen, t(tr.size_min), t(tr.size_max), (n, 3))
    offset = uniform(gen, t(tr.offset_min), t(tr.offset_max), (n, 3))
    offset[:, 2] += size[:, 2] / 2
    h = size / 2
    z_bot = offset[:, 2] - h[:, 2]
    r = lambda lo, hi: uniform(gen, t(lo), t(hi), (n,))  # noqa: E731
    # mount body: full-ish footprint at the bottom of the box
    body_half = torch.stack([h[:, 0] * r(0.5, 1.0), h[:, 1] * r(0.5, 1.0), h[:, 2] * r(0.2, 0.45)], -1)
    body_c = torch.stack([offset[:, 0], offset[:, 1], z_bot + body_half[:, 2]], -1)
    # two fingers from the body's top to the box's far end, at the +-y edges (random opening)
    f_top = offset[:, 2] + h[:, 2]
    f_bot = z_bot + 2 * body_half[:, 2]
    f_thick = h[:, 1] * r(0.08, 0.2)
    f_half = torch.stack([h[:, 0] * r(0.3, 0.8), f_thick, (f_top - f_bot) / 2], -1)
    f_y = h[:, 1] - f_thick
    fa_c = torch.stack([offset[:, 0], offset[:, 1] + f_y, (f_top + f_bot) / 2], -1)
    fb_c = torch.stack([offset[:, 0], offset[:, 1] - f_y, (f_top + f_bot) / 2], -1)
    # camera body on one x side, anywhere along z
    side = torch.where(torch.rand(n, generator=gen, device=device) < 0.5, -1.0, 1.0)
    cam_half = torch.stack([h[:, 0] * r(0.15, 0.3), h[:, 1] * r(0.3, 0.6), h[:, 2] * r(0.15, 0.35)], -1)
    cam_z = z_bot + cam_half[:, 2] + r(0.0, 1.0) * (2 * h[:, 2] - 2 * cam_half[:, 2])
    cam_c = torch.stack([offset[:, 0] + side * (h[:, 0] - cam_half[:, 0]), offset[:, 1], cam_z], -1)
    part_centre = torch.stack([body_c, fa_c, fb_c, cam_c], 1)
    part_half = torch.stack([body_half, f_half, f_half, cam_half], 1)
    part_active = torch.ones(n, 4, dtype=torch.bool, device=device)
    part_active[:, 3] = torch.rand(n, generator=gen, device=device) < 0.5
    # cable loop: a half circle in the x-z plane bulging out on the side opposite the camera
    rad = torch.minimum(torch.full_like(h[:, 0], 0.006), 0.2 * torch.minimum(h[:, 0], h[:, 2]))
    loop_r = r(0.3, 0.8) * (torch.minimum(h[:, 0], h[:, 2]) - rad)
    cx = offset[:, 0] - side * (h[:, 0] - loop_r - rad)
    cy = offset[:, 1] + r(-0.5, 0.5) * h[:, 1]
    cz = offset[:, 2] + r(-1.0, 1.0) * (h[:, 2] - loop_r - rad)
    phis = torch.linspace(-math.pi / 2, math.pi / 2, TOOL_CABLE_SEGMENTS + 1, dtype=f, device=device)
    px = cx[:, None] - side[:, None] * loop_r[:, None] * torch.cos(phis)[None]
    pz = cz[:, None] + loop_r[:, None] * torch.sin(phis)[None]
    pts = torch.stack([px, cy[:, None].expand_as(px), pz], -1)  # (N, S+1, 3)
    cable_active = (torch.rand(n, generator=gen, device=device) < 0.5)[:, None].expand(n, TOOL_CABLE_SEGMENTS)
    return ToolSample(
        size=size,
        offset=offset,
        part_centre=part_centre,
        part_half=part_half,
        part_active=part_active,
        cable_p0=pts[:, :-1].contiguous(),
        cable_p1=pts[:, 1:].contiguous(),
        cable_radius=rad[:, None].expand(n, TOOL_CABLE_SEGMENTS).contiguous(),
        cable_active=cable_active.contiguous(),
    )


def pack_prism(
    cx: torch.Tensor,
    cy: torch.Tensor,
    yaw: torch.Tensor,
    hx: torch.Tensor,
    hy: torch.Tensor,
    rr: torch.Tensor,
    zc: torch.Tensor,
    hz: torch.Tensor,
) -> torch.Tensor:
    """Packed prisms (..., PRISM_DIM) from their fields (each (...))."""
    return torch.stack([cx, cy, torch.cos(yaw), torch.sin(yaw), hx, hy, rr, zc, hz], dim=-1)


def fixture_prisms(
    fixtures: tuple[FixtureConfig, ...], device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fixtures as upright prisms (F, PRISM_DIM) and their cylinder flags (F,).

    Raises:
        WorkcellError: a fixture is tilted (the training world models fixtures as upright prisms).
    """
    rows, cyl = [], []
    for i, fx in enumerate(fixtures):
        roll, pitch, yaw = fx.pose.rpy
        if abs(roll) > 1e-6 or abs(pitch) > 1e-6:
            raise WorkcellError(
                f"fixtures[{i}].pose.rpy",
                fx.pose.rpy,
                "roll = pitch = 0 (upright fixtures) in the training world",
            )
        x, y, z = fx.pose.xyz
        sx, sy, sz = fx.size
        if fx.shape == "box":
            rows.append([x, y, math.cos(yaw), math.sin(yaw), sx / 2, sy / 2, 0.0, z, sz / 2])
            cyl.append(False)
        else:
            rows.append([x, y, 1.0, 0.0, 0.0, 0.0, sx / 2, z, sz / 2])
            cyl.append(True)
    t = torch.tensor(rows, dtype=torch.float32, device=device).reshape(-1, PRISM_DIM)
    return t, torch.tensor(cyl, dtype=torch.bool, device=device)


@dataclass
class ObstacleCandidates:
    """Candidate obstacles (N, K, T) before the validity checks of the world.

    Attributes:
        prism: (N, K, T, PRISM_DIM) packed upright prisms at t = 0, world frame.
        is_cyl: (N, K, T) bool.
        velocity: (N, K, T, 2) xy velocity [m/s].
        present: (N, K) bool, slots used this episode (count drawn from the workcell range).
    """

    prism: torch.Tensor
    is_cyl: torch.Tensor
    velocity: torch.Tensor
    present: torch.Tensor


def sample_obstacle_candidates(
    wc: Workcell,
    n: int,
    tries: int,
    path_mid_xy: torch.Tensor,
    toward_time_s: tuple[float, float],
    gen: torch.Generator,
    device: torch.device,
    block_path_fraction: float = 0.0,
    path_ends: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> ObstacleCandidates:
    """Draw ``tries`` candidate obstacles for each of the K slots of N environments.

    Obstacles stand on the workspace floor (the bottom face of the workspace box) with footprint
    centres inside the workspace footprint. A moving obstacle heads, with probability
    ``toward_path_fraction``, for the middle of the EE path ``path_mid_xy`` (N, 2) [m], which it
    reaches after a time drawn from ``toward_time_s``; otherwise its heading is uniform.

    With probability ``block_path_fraction`` a slot (all its tries alike) is a static path blocker
    (needs ``path_ends``: the EE start and target, (N, 3) each, world frame [m]): each try puts its
    centre at a random point of the middle 40 % of the straight path (within 3 cm), tall enough to
    stand 5 cm above the path there (capped at ``height_max``), so the straight path runs into it.
    """
    f = torch.float32
    o = wc.obstacles
    K = o.count_max
    shape = (n, K, tries)
    ws = wc.workspace
    cxw, cyw, czw = ws.pose.xyz
    yaw_ws = ws.pose.rpy[2]
    z0 = czw - ws.size[2] / 2
    tt = lambda v: torch.tensor(v, dtype=f, device=device)  # noqa: E731

    def u(lo: float, hi: float) -> torch.Tensor:
        return uniform(gen, tt(lo), tt(hi), shape)

    lx, ly = u(-ws.size[0] / 2, ws.size[0] / 2), u(-ws.size[1] / 2, ws.size[1] / 2)
    cw, sw = math.cos(yaw_ws), math.sin(yaw_ws)
    x, y = cxw + cw * lx - sw * ly, cyw + sw * lx + cw * ly
    height = u(o.height_min, o.height_max)
    shape_idx = torch.randint(0, len(o.shapes), shape, generator=gen, device=device)
    is_cyl = torch.tensor([s == "cylinder" for s in o.shapes], device=device)[shape_idx]
    fa, fb = u(o.footprint_min, o.footprint_max) / 2, u(o.footprint_min, o.footprint_max) / 2
    yaw = u(-math.pi, math.pi)
    zero = torch.zeros_like(fa)
    hx = torch.where(is_cyl, zero, fa)
    hy = torch.where(is_cyl, zero, fb)
    rr = torch.where(is_cyl, fa, zero)
    yaw = torch.where(is_cyl, zero, yaw)
    moving = torch.rand(shape, generator=gen, device=device) < o.moving_fraction
    speed = torch.where(moving, u(o.speed_min, o.speed_max), zero)
    heading = u(-math.pi, math.pi)
    vel = torch.stack([torch.cos(heading), torch.sin(heading)], -1) * speed[..., None]
    # path-crossing obstacles: start where they reach the path middle after time T
    toward = moving & (torch.rand(shape, generator=gen, device=device) < o.toward_path_fraction)
    T = u(*toward_time_s)
    start = path_mid_xy[:, None, None, :] - vel * T[..., None]
    x = torch.where(toward, start[..., 0], x)
    y = torch.where(toward, start[..., 1], y)
    if block_path_fraction > 0 and path_ends is not None:
        block = torch.rand((n, K, 1), generator=gen, device=device) < block_path_fraction
        block = block.expand(shape)
        p0, p1 = path_ends[0][:, None, None, :], path_ends[1][:, None, None, :]
        p = p0 + u(0.3, 0.7)[..., None] * (p1 - p0)  # (n, K, T, 3)
        x = torch.where(block, p[..., 0] + u(-0.03, 0.03), x)
        y = torch.where(block, p[..., 1] + u(-0.03, 0.03), y)
        need = (p[..., 2] - z0 + 0.05).clamp(max=o.height_max)
        height = torch.where(block, torch.maximum(height, need), height)
        vel = torch.where(block[..., None], torch.zeros_like(vel), vel)
    prism = pack_prism(x, y, yaw, hx, hy, rr, z0 + height / 2, height / 2)
    count = torch.randint(o.count_min, K + 1, (n,), generator=gen, device=device)
    present = torch.arange(K, device=device)[None, :] < count[:, None]
    return ObstacleCandidates(prism=prism, is_cyl=is_cyl, velocity=vel, present=present)


def bounce(
    prism: torch.Tensor,
    velocity: torch.Tensor,
    dt: float,
    centre_xy: torch.Tensor,
    half_xy: torch.Tensor,
    yaw: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Move obstacles one tick; a centre that leaves the workspace footprint is reflected back in.

    Args:
        prism: (N, K, PRISM_DIM) obstacles; velocity: (N, K, 2) world xy [m/s].
        centre_xy: (2,) workspace centre; half_xy: (2,) workspace half size; yaw: workspace yaw [rad].

    Returns:
        The moved prisms and the velocities (the normal component flipped where they bounced).
    """
    c, s = math.cos(yaw), math.sin(yaw)
    xy = prism[..., :2] + velocity * dt - centre_xy
    lx, ly = c * xy[..., 0] + s * xy[..., 1], -s * xy[..., 0] + c * xy[..., 1]
    vx, vy = c * velocity[..., 0] + s * velocity[..., 1], -s * velocity[..., 0] + c * velocity[..., 1]
    loc = torch.stack([lx, ly], -1)
    vloc = torch.stack([vx, vy], -1)
    over, under = (loc > half_xy) & (vloc > 0), (loc < -half_xy) & (vloc < 0)  # moving out: bounce
    loc = torch.where(over, 2 * half_xy - loc, torch.where(under, -2 * half_xy - loc, loc))
    vloc = torch.where(over | under, -vloc, vloc)
    out = prism.clone()
    out[..., 0] = centre_xy[0] + c * loc[..., 0] - s * loc[..., 1]
    out[..., 1] = centre_xy[1] + s * loc[..., 0] + c * loc[..., 1]
    vel = torch.stack([c * vloc[..., 0] - s * vloc[..., 1], s * vloc[..., 0] + c * vloc[..., 1]], -1)
    return out, vel
