import numpy as np
import torch

from toolaware_core.geometry.transforms import make_transform
from toolaware_core.perception.features import build_proprio, proprio_dim
from toolaware_core.perception.self_geometry import SelfDistance, voxel_centres_world
from toolaware_core.robot import load_chain


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def _box_sdf(p: np.ndarray, half: np.ndarray) -> float:
    q = np.abs(p) - half
    return float(np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0.0))


def _proprio(chain, q: np.ndarray, size, offset) -> torch.Tensor:
    qt = torch.as_tensor(q, dtype=torch.float32)[None]
    T = torch.as_tensor(chain.link_pose(q, chain.ee_frame), dtype=torch.float32)[None]
    return build_proprio(
        qt[:, None].expand(1, 3, -1),
        T,
        T,
        torch.tensor([size], dtype=torch.float32),
        torch.tensor([offset], dtype=torch.float32),
        torch.ones(1),
    )


def test_self_distance_matches_brute_force(tiny_workcell):
    chain = load_chain(tiny_workcell)
    sd = SelfDistance.from_workcell(tiny_workcell, chain)
    rng = np.random.default_rng(0)
    cells = voxel_centres_world(tiny_workcell).reshape(-1, 3)  # base = world in this cell
    T_wb = make_transform(tiny_workcell.robot.base.xyz, tiny_workcell.robot.base.rpy)
    assert np.allclose(T_wb, np.eye(4))
    qs = []
    while len(qs) < 3:  # configurations that bring the flange into the workspace box
        q = chain.q_home + rng.uniform(-1.2, 1.2, chain.nq)
        p = chain.link_pose(q, chain.ee_frame)[:3, 3]
        if 0.25 < p[0] < 0.75 and abs(p[1]) < 0.45 and 0.05 < p[2] < 0.5:
            qs.append(q)
    for q in qs:
        size, offset = (0.1, 0.14, 0.12), (0.01, -0.02, 0.08)
        pr = _proprio(chain, q, size, offset)
        assert pr.shape == (1, proprio_dim(chain.nq))
        got = sd(pr).reshape(-1).numpy()
        seg = chain.capsule_segments(q)
        T_bf = chain.link_pose(q, chain.ee_frame)
        ref = []
        for p in cells:
            d_body = min(
                _point_segment(p, seg[i, 0], seg[i, 1]) - c.radius for i, c in enumerate(chain.capsules)
            )
            local = T_bf[:3, :3].T @ (p - T_bf[:3, 3]) - np.asarray(offset)
            ref.append(min(d_body, _box_sdf(local, np.asarray(size) / 2)))
        np.testing.assert_allclose(got, np.asarray(ref), atol=2e-4)
        assert got.min() < 0.1  # the arm passes through the workspace grid
