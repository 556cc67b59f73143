"""Collision capsules per link, from URDF primitives or fitted to link meshes.

A capsule is the set of points within ``radius`` of the segment p0-p1 (link frame, metres).
URDF cylinders become capsules of the same radius and axis (the caps add ``radius`` at each end,
an intentional, conservative approximation), spheres become zero-length capsules, boxes a capsule
along their longest edge, meshes a capsule along their principal axis (trimesh).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from toolaware_core.geometry.transforms import make_transform

if TYPE_CHECKING:
    from toolaware_core.robot.model import RobotModel


@dataclass(frozen=True)
class Capsule:
    """A capsule attached to a link."""

    link: str
    """Name of the link (its body frame) the capsule moves with."""
    p0: np.ndarray
    """First segment end point in the link frame (3,) [m]."""
    p1: np.ndarray
    """Second segment end point in the link frame (3,) [m]."""
    radius: float
    """Radius [m]."""


def _from_axis(link: str, T: np.ndarray, half_len: float, radius: float) -> Capsule:
    a = T[:3, :3] @ np.array([0.0, 0.0, half_len])
    return Capsule(link, T[:3, 3] - a, T[:3, 3] + a, float(radius))


def fit_capsule_to_points(link: str, pts: np.ndarray) -> Capsule:
    """Smallest-radius capsule along the principal axis that holds ``pts`` (N, 3)."""
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    axis = vt[0]
    t = (pts - c) @ axis
    radial = np.linalg.norm((pts - c) - np.outer(t, axis), axis=1)
    r = float(radial.max())
    # Shortest segment that keeps every point within r: a point at axial t and radial d may
    # stick out past a segment end by at most sqrt(r^2 - d^2).
    reach = np.sqrt(np.maximum(r * r - radial * radial, 0.0))
    lo, hi = float((t + reach).min()), float((t - reach).max())
    if lo > hi:
        lo = hi = float((t.min() + t.max()) / 2)
    return Capsule(link, c + lo * axis, c + hi * axis, r)


def _resolve_mesh(filename: str, urdf_dir: Path) -> Path:
    if filename.startswith("package://"):
        filename = filename[len("package://") :].split("/", 1)[-1]
    if filename.startswith("file://"):
        filename = filename[len("file://") :]
    p = Path(filename)
    return p if p.is_absolute() else urdf_dir / p


def capsules_from_urdf(urdf_path: Path) -> list[Capsule]:
    """Capsules of every link's collision elements (falls back to visual meshes)."""
    import trimesh
    import yourdfpy

    urdf = yourdfpy.URDF.load(
        str(urdf_path), build_scene_graph=False, load_meshes=False, load_collision_meshes=False
    )
    out: list[Capsule] = []
    for link in urdf.robot.links:
        elements = link.collisions or link.visuals
        for el in elements:
            T = el.origin if el.origin is not None else np.eye(4)
            g = el.geometry
            if g.cylinder is not None:
                out.append(_from_axis(link.name, T, g.cylinder.length / 2, g.cylinder.radius))
            elif g.sphere is not None:
                out.append(_from_axis(link.name, T, 0.0, g.sphere.radius))
            elif g.box is not None:
                size = np.asarray(g.box.size, float)
                k = int(np.argmax(size))
                rot = np.eye(4)
                if k != 2:  # put the longest edge on z
                    rot = make_transform((0, 0, 0), (np.pi / 2, 0, 0) if k == 1 else (0, np.pi / 2, 0))
                others = np.delete(size, k)
                r = float(np.linalg.norm(others) / 2)
                out.append(_from_axis(link.name, T @ rot, max(size[k] / 2 - r, 0.0), r))
            elif g.mesh is not None:
                mesh: trimesh.Trimesh = trimesh.load(  # type: ignore[assignment]
                    str(_resolve_mesh(g.mesh.filename, urdf_path.parent)), force="mesh"
                )
                scale = np.asarray(g.mesh.scale if g.mesh.scale is not None else 1.0, float)
                pts = (np.asarray(mesh.vertices) * scale) @ T[:3, :3].T + T[:3, 3]
                out.append(fit_capsule_to_points(link.name, pts))
    return out


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Shortest distance between segments p0-p1 and q0-q1 [m] (Ericson, Real-Time Collision Detection 5.1.9)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    eps = 1e-12
    if a <= eps and e <= eps:
        return float(np.linalg.norm(r))
    if a <= eps:
        s, t = 0.0, np.clip(f / e, 0, 1)
    else:
        c = d1 @ r
        if e <= eps:
            t, s = 0.0, np.clip(-c / a, 0, 1)
        else:
            b = d1 @ d2
            den = a * e - b * b
            s = np.clip((b * f - c * e) / den, 0, 1) if den > eps else 0.0
            t = (b * s + f) / e
            if t < 0:
                t, s = 0.0, np.clip(-c / a, 0, 1)
            elif t > 1:
                t, s = 1.0, np.clip((b - c) / a, 0, 1)
    return float(np.linalg.norm((p0 + d1 * s) - (q0 + d2 * t)))


def self_collision_pairs(robot: RobotModel) -> list[tuple[int, int]]:
    """Capsule pairs to check for self-collision.

    Excluded, as a setup assistant would: capsules of the same or adjacent links (parent-child in
    the kinematic tree, fixed joints merged) and pairs that already touch at the home configuration.
    """
    model = robot.model
    frame_joint = {f.name: int(f.parentJoint) for f in model.frames}
    seg = robot.capsule_segments(robot.q_home)
    pairs = []
    for i, ci in enumerate(robot.capsules):
        for j in range(i + 1, len(robot.capsules)):
            cj = robot.capsules[j]
            ji, jj = frame_joint[ci.link], frame_joint[cj.link]
            if ji == jj or model.parents[ji] == jj or model.parents[jj] == ji:
                continue
            if segment_distance(seg[i, 0], seg[i, 1], seg[j, 0], seg[j, 1]) <= ci.radius + cj.radius:
                continue
            pairs.append((i, j))
    return pairs
