"""Learned SDF: z-buffer occlusion, smoke training whose loss falls, the runtime field."""

from __future__ import annotations

import numpy as np
import torch

from toolaware_core.baselines.field import PerceptionInput
from toolaware_core.baselines.lsdf import LearnedSdfField, load_lsdf
from toolaware_core.baselines.lsdf_data import SceneConfig, SceneGenerator, zbuffer_visible
from toolaware_core.baselines.lsdf_train import TrainConfig, train_lsdf
from toolaware_core.robot import load_chain


def test_zbuffer_hides_the_point_behind() -> None:
    T = np.eye(4)  # camera at the origin looking along +z
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.5, 0.0, 2.0]])
    vis = zbuffer_visible(pts, T, (90.0, 90.0), (8, 8), 0.01, (0.3, 3.0))
    assert vis.tolist() == [True, False, True]


def test_scene_labels_are_obstacle_distances(tiny_workcell) -> None:  # noqa: ANN001
    g = SceneGenerator(tiny_workcell, load_chain(tiny_workcell), SceneConfig(queries=64), seed=0)
    vox, q, queries, sdf, obst = g.sample()
    assert vox.shape == tiny_workcell.grid_shape and vox.sum() > 0
    assert queries.shape == (64, 3) and sdf.shape == (64,) and len(obst) >= 1
    assert (sdf < 0.05).any()  # near-surface queries exist


def test_smoke_training_loss_falls_and_field_answers(tiny_workcell, tmp_path) -> None:  # noqa: ANN001
    torch.set_num_threads(1)
    out = tmp_path / "lsdf.pt"
    m = train_lsdf(
        tiny_workcell,
        out,
        TrainConfig(scenes=12, val_scenes=4, steps=60, batch=6, queries=128, lr=3e-3),
        scene_cfg=SceneConfig(queries=256, image=(48, 32), surface_density=8000.0),
    )
    assert m["loss_last"] < 0.7 * m["loss_first"]
    net, meta = load_lsdf(out, tiny_workcell)
    assert meta["workcell_hash"] and meta["metrics"]["steps"] == 60
    chain = load_chain(tiny_workcell)
    f = LearnedSdfField(tiny_workcell, chain, net, grid_res=0.08)
    pts = np.random.default_rng(0).uniform([0.2, -0.5, 0.0], [0.8, 0.5, 0.6], (500, 3)).astype(np.float32)
    f.update(PerceptionInput(q=chain.q_home, stamp=0.0, points=pts))
    d = f.distance(torch.tensor([[0.5, 0.0, 0.3], [0.5, 0.0, -0.02]]))
    assert d.shape == (2,) and torch.isfinite(d).all()
    assert float(d[1]) < 0  # inside the table (exact fixture distance)
