"""Training scenes for the learned SDF: random obstacles and robot poses seen by the workcell camera.

Each scene: a robot configuration near home, 1 to ``max_obstacles`` boxes / cylinders standing on the
table in the workspace, the default tool on the flange. The camera cloud is rendered by sampling the
surfaces of everything (obstacles, robot capsules, tool box, table top) and keeping, per pixel of a
coarse image from the camera's pose and field of view, only the points at the nearest depth (a
z-buffer: occlusion between objects and self-occlusion are both modelled). The cloud is voxelized
into the workspace grid (robot, tool and table included, as a real camera sees them); the labels are
the exact signed distances to the obstacles only (:mod:`toolaware_core.baselines.shapes`) at query
points spread over the workspace and concentrated near the obstacle surfaces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from toolaware_core.baselines.field import fixture_primitives
from toolaware_core.baselines.shapes import Primitive, union_sdf
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.perception.voxelizer import VoxelGridSpec, voxelize_numpy
from toolaware_core.robot.chain import KinematicChain
from toolaware_core.workcell.schema import Workcell


@dataclass(frozen=True)
class SceneConfig:
    """Randomization of the training scenes."""

    max_obstacles: int = 2
    """Obstacles per scene (1 to this)."""
    q_spread: tuple[float, ...] = (0.8, 0.5, 0.5, 0.8, 0.6, 1.0)
    """Half-range of the uniform joint offsets from home [rad] (cycled if shorter than nq)."""
    image: tuple[int, int] = (96, 64)
    """Z-buffer image width, height [px]."""
    surface_density: float = 40000.0
    """Surface samples per square metre."""
    depth_tol: float = 0.015
    """Points within this of the pixel's nearest depth are visible [m]."""
    queries: int = 1024
    """Query points per scene (half uniform, half near surfaces)."""
    near_sigma: float = 0.04
    """Std of the offset of near-surface queries [m]."""


def _box_surface(rng: np.random.Generator, size: np.ndarray, n: int) -> np.ndarray:
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]] * 2)
    face = rng.choice(6, n, p=areas / areas.sum())
    p = rng.uniform(-0.5, 0.5, (n, 3)) * size
    axis = face % 3
    p[np.arange(n), axis] = np.where(face < 3, -0.5, 0.5) * size[axis]
    return p


def _cylinder_surface(rng: np.random.Generator, r: float, h: float, n: int) -> np.ndarray:
    side, cap = 2 * np.pi * r * h, np.pi * r * r
    top = rng.random(n) < cap / (side + cap)
    th = rng.uniform(0, 2 * np.pi, n)
    rad = np.where(top, r * np.sqrt(rng.random(n)), r)
    z = np.where(top, h / 2, rng.uniform(-h / 2, h / 2, n))
    return np.column_stack([rad * np.cos(th), rad * np.sin(th), z])


def _capsule_surface(rng: np.random.Generator, a: np.ndarray, b: np.ndarray, r: float, n: int) -> np.ndarray:
    t = rng.random((n, 1))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return a + t * (b - a) + r * d


def prim_surface(rng: np.random.Generator, prim: Primitive, density: float) -> np.ndarray:
    """Uniform-ish samples (M, 3) on the surface of a primitive, world frame."""
    s = np.asarray(prim.size, float)
    if prim.shape == "box":
        area = 2 * (s[0] * s[1] + s[1] * s[2] + s[0] * s[2])
        local = _box_surface(rng, s, max(50, int(area * density)))
    else:
        r, h = s[0] / 2, s[2]
        local = _cylinder_surface(rng, r, h, max(50, int((2 * np.pi * r * h + np.pi * r * r) * density)))
    T = prim.T_world_obstacle
    return local @ T[:3, :3].T + T[:3, 3]


def zbuffer_visible(points: np.ndarray, T_world_camera: np.ndarray, fov_deg: tuple[float, float],
                    image: tuple[int, int], depth_tol: float, depth_range: tuple[float, float]) -> np.ndarray:  # fmt: skip
    """Boolean mask (M,) of points visible from the camera (nearest depth per coarse pixel)."""
    p = (points - T_world_camera[:3, 3]) @ T_world_camera[:3, :3]  # optical frame: z forward
    z = p[:, 2]
    w, h = image
    fx = (w / 2) / np.tan(np.radians(fov_deg[0]) / 2)
    fy = (h / 2) / np.tan(np.radians(fov_deg[1]) / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(p[:, 0] / z * fx + w / 2)
        v = np.floor(p[:, 1] / z * fy + h / 2)
    ok = (z > depth_range[0]) & (z < depth_range[1]) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    pix = np.where(ok, v * w + u, -1).astype(np.int64)
    nearest = np.full(w * h, np.inf)
    np.minimum.at(nearest, pix[ok], z[ok])
    vis = np.zeros(len(points), bool)
    vis[ok] = z[ok] <= nearest[pix[ok]] + depth_tol
    return vis


class SceneGenerator:
    """Draws (voxels, q, query points, SDF labels) training samples for one workcell."""

    def __init__(
        self, workcell: Workcell, chain: KinematicChain, cfg: SceneConfig | None = None, seed: int = 0
    ) -> None:
        self.wc, self.chain = workcell, chain
        self.cfg = cfg or SceneConfig()
        self.rng = np.random.default_rng(seed)
        self.spec = VoxelGridSpec.from_workcell(workcell)
        self.cam = workcell.cameras[0]
        self.T_world_camera = make_transform(self.cam.pose.xyz, self.cam.pose.rpy)
        self.fixtures = fixture_primitives(workcell)
        ws = workcell.workspace
        self.T_world_ws = make_transform(ws.pose.xyz, ws.pose.rpy)
        self.half = np.asarray(ws.size) / 2
        self.table_top = max((f.pose.xyz[2] + f.size[2] / 2 for f in workcell.fixtures), default=0.0)

    def obstacles(self) -> list[Primitive]:
        """1 to max_obstacles random boxes / cylinders standing on the table inside the workspace."""
        r, o = self.rng, self.wc.obstacles
        out = []
        for _ in range(int(r.integers(1, self.cfg.max_obstacles + 1))):
            fp = float(r.uniform(o.footprint_min, min(o.footprint_max, 0.2)))
            h = float(r.uniform(o.height_min, o.height_max))
            xy = self.T_world_ws[:3, 3][:2] + r.uniform(-1, 1, 2) * (self.half[:2] - fp / 2)
            T = make_transform(
                (xy[0], xy[1], self.table_top + h / 2), (0.0, 0.0, float(r.uniform(-np.pi, np.pi)))
            )
            if r.random() < 0.5:
                out.append(Primitive("box", T, (fp, float(r.uniform(o.footprint_min, fp)), h)))
            else:
                out.append(Primitive("cylinder", T, (fp, fp, h)))
        return out

    def robot_points(self, q: np.ndarray) -> np.ndarray:
        """Surface samples of the capsules and the default tool box at q, world frame."""
        d = self.cfg.surface_density
        Twb = self.chain.T_world_base
        seg = self.chain.capsule_segments(q) @ Twb[:3, :3].T + Twb[:3, 3]
        pts = []
        for (a, b), cap in zip(seg, self.chain.capsules):
            area = 2 * np.pi * cap.radius * float(np.linalg.norm(b - a)) + 4 * np.pi * cap.radius**2
            pts.append(_capsule_surface(self.rng, a, b, cap.radius, max(50, int(area * d))))
        tb = self.wc.tool.default
        T_tool = Twb @ self.chain.link_pose(q, self.chain.ee_frame) @ make_transform(tb.offset, (0, 0, 0))
        pts.append(prim_surface(self.rng, Primitive("box", T_tool, tuple(tb.size)), d))  # type: ignore[arg-type]
        return np.concatenate(pts)

    def table_points(self) -> np.ndarray:
        """Samples of the table top under the workspace (grown by 0.2 m)."""
        n = int(4 * self.half[0] * self.half[1] * self.cfg.surface_density)
        xy = self.T_world_ws[:3, 3][:2] + self.rng.uniform(-1, 1, (n, 2)) * (self.half[:2] + 0.2)
        return np.column_stack([xy, np.full(n, self.table_top)])

    def sample(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[Primitive]]:
        """One scene: voxels (nx, ny, nz) float32, q (nq,), queries (Q, 3) world, sdf (Q,), obstacles."""
        c = self.cfg
        spread = np.resize(np.asarray(c.q_spread), self.chain.nq)
        q = np.clip(
            self.chain.q_home + self.rng.uniform(-1, 1, self.chain.nq) * spread,
            self.chain.q_lower,
            self.chain.q_upper,
        )
        obst = self.obstacles()
        pts = np.concatenate(
            [
                *(prim_surface(self.rng, p, c.surface_density) for p in obst),
                self.robot_points(q),
                self.table_points(),
            ]
        )
        vis = zbuffer_visible(
            pts, self.T_world_camera, self.cam.fov_deg, c.image, c.depth_tol, self.cam.range_m
        )
        vox = voxelize_numpy(pts[vis], self.spec)
        n_uni = c.queries // 2
        uni = self.T_world_ws[:3, 3] + self.rng.uniform(-1, 1, (n_uni, 3)) * (self.half + 0.1)
        surf = np.concatenate([prim_surface(self.rng, p, c.surface_density) for p in obst])
        near = surf[self.rng.integers(0, len(surf), c.queries - n_uni)] + self.rng.normal(
            scale=c.near_sigma, size=(c.queries - n_uni, 3)
        )
        queries = np.concatenate([uni, near])
        sdf = union_sdf(obst, torch.as_tensor(queries)).numpy()
        return vox, q, queries, sdf, obst

    def batch(self, n: int) -> dict[str, torch.Tensor]:
        """n scenes stacked: voxels (n, nx, ny, nz), q (n, nq), queries (n, Q, 3), sdf (n, Q)."""
        items = [self.sample() for _ in range(n)]
        return {
            "voxels": torch.as_tensor(np.stack([i[0] for i in items]), dtype=torch.float32),
            "q": torch.as_tensor(np.stack([i[1] for i in items]), dtype=torch.float32),
            "queries": torch.as_tensor(np.stack([i[2] for i in items]), dtype=torch.float32),
            "sdf": torch.as_tensor(np.stack([i[3] for i in items]), dtype=torch.float32),
        }
