"""Simulated depth camera: rays cast against the MuJoCo scene, with the workcell's noise model.

Two ray casters give the same depth image (a test compares them):

- ``warp``: every geom is tessellated once in its own frame; per frame the vertices are moved to the
  geom poses, the BVH of the merged world mesh is refitted, and one warp kernel casts all pixels on the
  CPU (one BVH query per ray).
- ``mujoco``: ``mj_multiRay`` on the analytic geoms.

``toolaware bench camera`` style numbers: see ``docs/runtime.md`` (warp is the faster and the default).

Noise (same fields as the training world, :class:`~toolaware_core.workcell.schema.CameraConfig`):
``z += N(0, (noise_base_m + noise_quadratic * z^2)^2)``; with probability ``dropout`` a pixel returns
nothing; with probability ``speckle`` it returns a uniform random depth in ``range_m``; returns outside
``range_m`` are dropped. Depth 0 means no return.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.workcell.schema import CameraConfig

RayBackend = Literal["warp", "mujoco"]


def pixel_rays(cam: CameraConfig) -> np.ndarray:
    """(H*W, 3) unit ray directions in the optical frame, row-major (v, u)."""
    w, h = cam.resolution
    fx, fy, cx, cy = cam.focal_lengths()
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, float)], axis=-1).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def apply_noise(z: np.ndarray, cam: CameraConfig, rng: np.random.Generator) -> np.ndarray:
    """Noisy depth (same shape as z) [m]; 0 = no return (see the module docstring)."""
    z = np.asarray(z, np.float64)
    hit = z > 0
    sigma = cam.noise_base_m + cam.noise_quadratic * z * z
    out = np.where(hit, z + rng.standard_normal(z.shape) * sigma, 0.0)
    lo, hi = cam.range_m
    u = rng.random(z.shape)
    speckle = u < cam.speckle
    out = np.where(speckle, rng.uniform(lo, hi, z.shape), out)
    drop = (u >= cam.speckle) & (u < cam.speckle + cam.dropout)
    out = np.where(drop | (out < lo) | (out > hi), 0.0, out)
    return out.astype(np.float32)


def _geom_mesh(gtype: int, size: np.ndarray) -> Any:
    """Triangle mesh of a MuJoCo primitive in its geom frame (trimesh)."""
    import mujoco
    import trimesh

    G = mujoco.mjtGeom
    if gtype == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size[:3])
    if gtype == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[16, 16])
    if gtype == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    if gtype == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    raise ToolawareError(f"camera geom type: got {gtype}; allowed: box, capsule, cylinder, sphere")


_KERNEL = None


def _warp_kernel() -> Any:
    global _KERNEL
    if _KERNEL is not None:
        return _KERNEL
    import warp as wp

    from toolaware_core.warp_setup import load_warp

    load_warp()  # quiet, initialized once

    @wp.kernel
    def cast(
        mesh: wp.uint64,
        origin: wp.vec3,
        dirs: wp.array(dtype=wp.vec3),  # type: ignore[valid-type]
        max_t: float,
        out: wp.array(dtype=float),  # type: ignore[valid-type]
    ) -> None:
        i = wp.tid()
        q = wp.mesh_query_ray(mesh, origin, dirs[i], max_t)
        t = max_t
        if q.result:  # type: ignore[attr-defined]
            t = q.t  # type: ignore[attr-defined]
        out[i] = t

    _KERNEL = cast
    return cast


class SimDepthCamera:
    """A depth camera of the workcell looking at a MuJoCo scene.

    Args:
        model: the compiled MuJoCo model.
        cam: the camera (pose T_world_camera, resolution, range, noise).
        backend: ``warp`` or ``mujoco``.
        seed: noise seed.
        geom_ids: geoms the camera sees (default: every geom).
    """

    def __init__(
        self,
        model: Any,
        cam: CameraConfig,
        backend: RayBackend = "warp",
        seed: int = 0,
        geom_ids: list[int] | None = None,
    ) -> None:
        if backend not in ("warp", "mujoco"):
            raise ToolawareError(f"camera backend: got {backend!r}; allowed: 'warp', 'mujoco'")
        self.model, self.cam, self.backend = model, cam, backend
        self.rng = np.random.default_rng(seed)
        T = make_transform(cam.pose.xyz, cam.pose.rpy)
        self.T_world_camera = T
        self.rays_cam = pixel_rays(cam)
        self.rays_world = np.ascontiguousarray(self.rays_cam @ T[:3, :3].T)
        self.geom_ids = list(range(model.ngeom)) if geom_ids is None else list(geom_ids)
        if backend == "warp":
            self._setup_warp()

    # -------------------------------------------------------------- warp
    def _setup_warp(self) -> None:
        import warp as wp

        self._kernel = _warp_kernel()
        self._wp = wp
        self._local: list[np.ndarray] = []
        faces = []
        off = 0
        for g in self.geom_ids:
            tm = _geom_mesh(int(self.model.geom_type[g]), np.asarray(self.model.geom_size[g]))
            self._local.append(np.asarray(tm.vertices, np.float64))
            faces.append(np.asarray(tm.faces, np.int32) + off)
            off += len(tm.vertices)
        self._faces = np.concatenate(faces).ravel()
        self._mesh: Any = None
        self._dirs: Any = wp.array(self.rays_world.astype(np.float32), dtype=wp.vec3, device="cpu")
        self._out = wp.zeros(len(self.rays_world), dtype=float, device="cpu")

    def refresh_geom(self, g: int) -> None:
        """Rebuild the mesh of geom g after its size changed (e.g. a new tool box)."""
        if self.backend != "warp" or g not in self.geom_ids:
            return
        k = self.geom_ids.index(g)
        tm = _geom_mesh(int(self.model.geom_type[g]), np.asarray(self.model.geom_size[g]))
        if len(tm.vertices) != len(self._local[k]):  # same primitive type keeps the topology
            raise ToolawareError("camera: a geom changed its primitive type; rebuild the camera")
        self._local[k] = np.asarray(tm.vertices, np.float64)

    def _world_vertices(self, data: Any) -> np.ndarray:
        R = np.asarray(data.geom_xmat[self.geom_ids], np.float64).reshape(-1, 3, 3)
        p = np.asarray(data.geom_xpos[self.geom_ids], np.float64)
        return np.concatenate([v @ R[k].T + p[k] for k, v in enumerate(self._local)]).astype(np.float32)

    def _cast_warp(self, data: Any) -> np.ndarray:
        """All geoms as one world-frame mesh: vertices moved each frame, BVH refitted, one query per ray."""
        wp = self._wp
        verts = self._world_vertices(data)
        if self._mesh is None:
            self._points = wp.array(verts, dtype=wp.vec3, device="cpu")
            self._mesh = wp.Mesh(
                points=self._points, indices=wp.array(self._faces, dtype=wp.int32, device="cpu")
            )
        else:
            self._points.assign(verts)
            self._mesh.refit()
        max_t = float(self.cam.range_m[1]) * 1.5
        wp.launch(
            self._kernel,
            dim=len(self.rays_world),
            inputs=[
                self._mesh.id,
                wp.vec3(*self.T_world_camera[:3, 3].astype(np.float32)),
                self._dirs,
                max_t,
                self._out,
            ],
            device="cpu",
        )
        t = self._out.numpy().astype(np.float64)
        return np.where(t < max_t, t, -1.0)

    # -------------------------------------------------------------- mujoco
    def _cast_mujoco(self, data: Any) -> np.ndarray:
        import mujoco

        n = len(self.rays_world)
        geomid = np.zeros(n, np.int32)
        dist = np.zeros(n, np.float64)
        mujoco.mj_multiRay(
            self.model,
            data,
            self.T_world_camera[:3, 3].astype(np.float64),
            self.rays_world.astype(np.float64).ravel(),
            None,
            1,
            -1,
            geomid,
            dist,
            None,
            n,
            float(self.cam.range_m[1]) * 1.5,
        )
        return dist

    # -------------------------------------------------------------- API
    def ray_distances(self, data: Any) -> np.ndarray:
        """(H*W,) distance along each unit pixel ray to the first surface [m]; -1 where none."""
        return self._cast_warp(data) if self.backend == "warp" else self._cast_mujoco(data)

    def depth(self, data: Any, noise: bool = True) -> np.ndarray:
        """(H, W) float32 depth image [m] (0 = no return)."""
        t = self.ray_distances(data)
        z = np.where(t > 0, t * self.rays_cam[:, 2], 0.0)
        w, h = self.cam.resolution
        z = z.reshape(h, w)
        if noise:
            return apply_noise(z, self.cam, self.rng)
        lo, hi = self.cam.range_m
        return np.where((z >= lo) & (z <= hi), z, 0.0).astype(np.float32)

    def points(self, depth: np.ndarray) -> np.ndarray:
        """(M, 3) float32 world points of the pixels with a return."""
        z = depth.reshape(-1)
        ok = z > 0
        pc = self.rays_cam[ok] * (z[ok] / self.rays_cam[ok, 2])[:, None]
        T = self.T_world_camera
        return (pc @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
