"""Ray casting against trimesh ray queries (embree/rtree) on the same scene."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch
import trimesh

from toolaware_core.geometry.raycast_torch import first_hit
from toolaware_core.geometry.transforms import rpy_to_matrix


def _trimesh_first_hit(mesh: Any, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    locs, idx, _ = mesh.ray.intersects_location(np.repeat(o[None], len(d), 0), d, multiple_hits=True)
    t = np.full(len(d), np.inf)
    if len(idx):
        dist = np.linalg.norm(locs - o, axis=1)
        np.minimum.at(t, idx, dist)
    return t


def _rays(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    o = np.array([0.5, -1.0, 0.7])
    target = rng.uniform([0.1, -0.4, -0.05], [0.9, 0.5, 0.6], size=(n, 3))
    d = target - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _capsule_mesh(p0: np.ndarray, p1: np.ndarray, r: float) -> trimesh.Trimesh:
    axis = p1 - p0
    L = float(np.linalg.norm(axis))
    if L < 1e-12:
        m = trimesh.creation.icosphere(subdivisions=5, radius=r)
        m.apply_translation(p0)
        return m
    m = trimesh.creation.capsule(height=L, radius=r, count=[96, 96])
    T = trimesh.geometry.align_vectors(np.array([0.0, 0.0, 1.0]), axis / L)
    T[:3, 3] = (p0 + p1) / 2
    m.apply_transform(T)
    return m


def _compare(t: np.ndarray, ref: np.ndarray, tol: float) -> None:
    both = np.isfinite(t) & np.isfinite(ref)
    agree = (np.isfinite(t) == np.isfinite(ref)).mean()
    assert agree > 0.995, agree  # only grazing rays of faceted meshes may disagree
    assert both.sum() > 50
    np.testing.assert_allclose(t[both], ref[both], atol=tol)


def test_capsules_match_trimesh() -> None:
    caps = [
        (np.array([0.3, 0.0, 0.1]), np.array([0.6, 0.2, 0.5]), 0.07),
        (np.array([0.5, -0.2, 0.3]), np.array([0.5, -0.2, 0.3]), 0.05),  # a sphere
        (np.array([0.2, 0.3, 0.2]), np.array([0.7, 0.3, 0.2]), 0.04),
    ]
    mesh = trimesh.util.concatenate([_capsule_mesh(*c) for c in caps])
    o, d = _rays(3000, 0)
    ref = _trimesh_first_hit(mesh, o, d)
    cap = tuple(torch.tensor(np.array(x), dtype=torch.float64) for x in zip(*caps))
    t = first_hit(torch.from_numpy(o), torch.from_numpy(d), capsule=cap).numpy()  # type: ignore[arg-type]
    _compare(t, ref, 2e-3)


def test_oriented_boxes_match_trimesh() -> None:
    boxes = [
        ((0.4, 0.1, 0.3), (0.3, -0.2, 0.9), (0.05, 0.1, 0.08)),
        ((0.6, -0.2, 0.1), (0, 0, 0), (0.1, 0.1, 0.1)),
    ]
    meshes, cs, Rs, hs = [], [], [], []
    for c, rpy, h in boxes:
        T = np.eye(4)
        T[:3, :3] = rpy_to_matrix(rpy)
        T[:3, 3] = c
        meshes.append(trimesh.creation.box(extents=2 * np.array(h), transform=T))
        cs.append(c)
        Rs.append(T[:3, :3])
        hs.append(h)
    o, d = _rays(3000, 1)
    ref = _trimesh_first_hit(trimesh.util.concatenate(meshes), o, d)
    obb = (
        torch.tensor(cs, dtype=torch.float64),
        torch.tensor(np.array(Rs)),
        torch.tensor(hs, dtype=torch.float64),
    )
    t = first_hit(torch.from_numpy(o), torch.from_numpy(d), obb=obb).numpy()
    _compare(t, ref, 1e-9)


@pytest.mark.parametrize("cylinder", [False, True])
def test_prisms_match_trimesh(cylinder: bool) -> None:
    rows, meshes = [], []
    specs = [(0.4, 0.1, 0.6, 0.08, 0.05, 0.07, 0.25, 0.25), (0.6, -0.25, -0.4, 0.1, 0.04, 0.05, 0.1, 0.1)]
    for cx, cy, yaw, hx, hy, r, zc, hz in specs:
        T = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
        T[:3, 3] = [cx, cy, zc]
        if cylinder:
            rows.append([cx, cy, 1.0, 0.0, 0.0, 0.0, r, zc, hz])
            meshes.append(trimesh.creation.cylinder(radius=r, height=2 * hz, sections=256, transform=T))
        else:
            rows.append([cx, cy, math.cos(yaw), math.sin(yaw), hx, hy, 0.0, zc, hz])
            meshes.append(trimesh.creation.box(extents=[2 * hx, 2 * hy, 2 * hz], transform=T))
    o, d = _rays(3000, 2)
    ref = _trimesh_first_hit(trimesh.util.concatenate(meshes), o, d)
    pr = torch.tensor(rows, dtype=torch.float64)
    t = first_hit(torch.from_numpy(o), torch.from_numpy(d), prism=(pr, torch.full((2,), cylinder))).numpy()
    _compare(t, ref, 1e-3 if cylinder else 1e-9)
