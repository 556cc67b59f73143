"""Collision capsules per link, from URDF primitives or fitted to link meshes.

A capsule is the set of points within ``radius`` of the segment p0-p1 (link frame, metres).
URDF cylinders become capsules of the same radius and axis (the caps add ``radius`` at each end,
an intentional, conservative approximation), spheres become zero-length capsules, boxes a capsule
along their longest edge, meshes a capsule along their principal axis (trimesh).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolaware_core.geometry.transforms import make_transform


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


def capsule_from_primitive(link: str, T: np.ndarray, kind: str, dims: dict) -> Capsule:
    """Capsule of one URDF primitive (``cylinder``, ``sphere`` or ``box``) placed at T in its link."""
    if kind == "cylinder":
        return _from_axis(link, T, float(dims["length"]) / 2, float(dims["radius"]))
    if kind == "sphere":
        return _from_axis(link, T, 0.0, float(dims["radius"]))
    if kind == "box":
        size = np.asarray(dims["size"], float)
        k = int(np.argmax(size))
        rot = np.eye(4)
        if k != 2:  # put the longest edge on z
            rot = make_transform((0, 0, 0), (np.pi / 2, 0, 0) if k == 1 else (0, np.pi / 2, 0))
        r = float(np.linalg.norm(np.delete(size, k)) / 2)
        return _from_axis(link, T @ rot, max(size[k] / 2 - r, 0.0), r)
    raise ValueError(f"unsupported primitive {kind!r}")


def capsules_from_urdf(urdf_path: Path) -> list[Capsule]:
    """Capsules of every link's collision elements (visual elements where a link has none).

    Primitives are converted exactly as :func:`capsule_from_primitive` does; meshes are loaded with
    trimesh and fitted with :func:`fit_capsule_to_points`.
    """
    import xml.etree.ElementTree as ET

    root = ET.parse(urdf_path).getroot()
    out: list[Capsule] = []
    for lk in root.findall("link"):
        name = lk.get("name", "")
        for el in lk.findall("collision") or lk.findall("visual"):
            o = el.find("origin")
            T = np.eye(4)
            if o is not None:
                xyz = [float(v) for v in o.get("xyz", "0 0 0").split()]
                rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
                T = make_transform(xyz, rpy)
            g = el.find("geometry")
            if g is None or len(g) == 0:
                continue
            shape = g[0]
            if shape.tag == "mesh":
                import trimesh

                fn = _resolve_mesh(shape.get("filename", ""), urdf_path.parent)
                mesh: trimesh.Trimesh = trimesh.load(str(fn), force="mesh")  # type: ignore[assignment]
                scale = np.array([float(v) for v in shape.get("scale", "1 1 1").split()])
                pts = (np.asarray(mesh.vertices) * scale) @ T[:3, :3].T + T[:3, 3]
                out.append(fit_capsule_to_points(name, pts))
            else:
                dims: dict = {}
                for k, v in shape.attrib.items():
                    dims[k] = [float(x) for x in v.split()] if k == "size" else float(v)
                out.append(capsule_from_primitive(name, T, shape.tag, dims))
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
