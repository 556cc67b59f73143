"""A readable summary of a workcell (``toolaware workcell show``)."""

from __future__ import annotations

import math
from pathlib import Path

from toolaware_core.workcell.schema import Workcell

REPO_ROOT = Path(__file__).resolve().parents[2]
WORKCELLS_DIR = REPO_ROOT / "workcells"
DEFAULT_WORKCELL_PATH = WORKCELLS_DIR / "indy7_paper.yaml"
"""The paper's cell, the default of every command."""


def _v(v: tuple[float, ...], nd: int = 3) -> str:
    return "(" + ", ".join(f"{x:.{nd}g}" for x in v) + ")"


def summarize(wc: Workcell) -> str:
    """Multi-line text: grid shape, robot, cameras, fixtures, ranges, limits."""
    ws = wc.workspace
    nx, ny, nz = ws.grid_shape
    lines = [
        f"workcell   {wc.name}",
        f"robot      {wc.robot.model}  base xyz {_v(wc.robot.base.xyz)} rpy {_v(wc.robot.base.rpy)}"
        f"  flange '{wc.robot.ee_frame or 'flange'}'",
        f"workspace  centre {_v(ws.pose.xyz)} size {_v(ws.size)} m, resolution {ws.resolution} m"
        f" -> grid {nx} x {ny} x {nz} = {nx * ny * nz} cells",
    ]
    for c in wc.cameras:
        fx, fy, _, _ = c.focal_lengths()
        w, h = c.resolution
        hfov = math.degrees(2 * math.atan(w / (2 * fx)))
        vfov = math.degrees(2 * math.atan(h / (2 * fy)))
        lines.append(
            f"camera     {c.name}: {w} x {h} px, fov {hfov:.0f} x {vfov:.0f} deg, range {_v(c.range_m)} m,"
            f" {c.rate_hz:g} Hz, at {_v(c.pose.xyz)}"
        )
    for f in wc.fixtures:
        lines.append(f"fixture    {f.name}: {f.shape} {_v(f.size)} m at {_v(f.pose.xyz)}")
    t = wc.targets
    lines.append(
        f"targets    position {_v(t.position_min)} .. {_v(t.position_max)} m (base frame),"
        f" clearance >= {t.min_clearance_m} m"
    )
    tr = wc.tool
    lines.append(
        f"tool       default size {_v(tr.default.size)} offset {_v(tr.default.offset)} m;"
        f" training sizes {_v(tr.size_min)} .. {_v(tr.size_max)} m"
    )
    o = wc.obstacles
    lines.append(
        f"obstacles  {o.count_min}..{o.count_max} of {list(o.shapes)}, footprint"
        f" {o.footprint_min}..{o.footprint_max} m, height {o.height_min}..{o.height_max} m,"
        f" speed {o.speed_min}..{o.speed_max} m/s"
    )
    lines.append(
        f"limits     EE speed {wc.limits.ee_speed} m/s, joint speed {wc.limits.joint_speed_fraction} x limit"
    )
    cc = wc.control
    lines.append(
        f"control    {cc.rate_hz:g} Hz, critic threshold {cc.critic_threshold},"
        f" mode {cc.mode}, episodes {cc.episode_s:g} s"
    )
    return "\n".join(lines)
