"""Analytic SDFs against brute-force surface sampling; the ground-truth field."""

from __future__ import annotations

import numpy as np
import torch

from toolaware_core.baselines.field import GroundTruthField, PerceptionInput
from toolaware_core.baselines.grid_sdf import GridSDF, GridSpec
from toolaware_core.baselines.shapes import Primitive, primitive_sdf
from toolaware_core.geometry.transforms import make_transform


def _box_surface(size: np.ndarray, n: int = 60) -> np.ndarray:
    g = np.linspace(-0.5, 0.5, n)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    u, v = uu.ravel(), vv.ravel()
    faces = []
    for axis in range(3):
        for sign in (-0.5, 0.5):
            p = np.zeros((u.size, 3))
            others = [a for a in range(3) if a != axis]
            p[:, axis] = sign
            p[:, others[0]], p[:, others[1]] = u, v
            faces.append(p * size)
    return np.concatenate(faces)


def test_box_sdf_matches_brute_force_outside_and_inside() -> None:
    size = np.array([0.2, 0.1, 0.3])
    T = make_transform((0.5, 0.1, 0.2), (0.3, -0.2, 0.7))
    prim = Primitive("box", T, tuple(size))  # type: ignore[arg-type]
    surf = _box_surface(size) @ T[:3, :3].T + T[:3, 3]
    rng = np.random.default_rng(0)
    pts = T[:3, 3] + rng.uniform(-0.3, 0.3, (200, 3))
    d = primitive_sdf(prim, torch.as_tensor(pts)).numpy()
    brute = np.linalg.norm(pts[:, None] - surf[None], axis=-1).min(axis=1)
    local = (pts - T[:3, 3]) @ T[:3, :3]
    inside = np.all(np.abs(local) <= size / 2, axis=1)
    assert inside.any() and (~inside).any()
    np.testing.assert_allclose(np.abs(d), brute, atol=0.006)  # surface sampled every 5 mm at most
    assert np.all(d[inside] <= 0) and np.all(d[~inside] > 0)


def test_cylinder_sdf_known_values() -> None:
    prim = Primitive("cylinder", make_transform((1.0, 0.0, 0.0), (0, 0, 0)), (0.2, 0.2, 0.4))
    p = torch.tensor(
        [[1.3, 0.0, 0.0], [1.0, 0.0, 0.5], [1.0, 0.0, 0.0], [1.4, 0.0, 0.5]], dtype=torch.float64
    )
    d = primitive_sdf(prim, p).numpy()
    np.testing.assert_allclose(d, [0.2, 0.3, -0.1, np.hypot(0.3, 0.3)], atol=1e-12)


def test_ground_truth_field_includes_table(workcell) -> None:  # noqa: ANN001
    f = GroundTruthField(workcell)
    f.update(PerceptionInput(q=np.zeros(6), stamp=0.0, obstacles=()))
    d = f.distance(torch.tensor([[0.5, 0.0, 0.3]])).item()
    assert abs(d - 0.3) < 1e-6  # table top at z = 0


def test_grid_sdf_interpolates_a_linear_field_exactly() -> None:
    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (5, 6, 7))
    g = GridSDF.from_function(spec, lambda p: p[:, 0] + 2 * p[:, 1] - p[:, 2])
    q = torch.tensor([[0.13, 0.27, 0.41], [0.05, 0.45, 0.59]])
    np.testing.assert_allclose(g(q).numpy(), (q[:, 0] + 2 * q[:, 1] - q[:, 2]).numpy(), atol=1e-5)


def test_grid_sdf_grows_outside_the_grid() -> None:
    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (3, 3, 3))
    g = GridSDF.from_function(spec, lambda p: torch.zeros(len(p)))
    np.testing.assert_allclose(
        g(torch.tensor([[0.1, 0.1, 0.5], [-0.3, 0.1, 0.1]])).numpy(), [0.3, 0.3], atol=1e-6
    )
