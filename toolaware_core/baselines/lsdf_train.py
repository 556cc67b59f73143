"""Training of the learned SDF on generated scenes (``toolaware train lsdf``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from toolaware_core.baselines.lsdf import LsdfConfig, LsdfNet, lsdf_loss, save_lsdf
from toolaware_core.baselines.lsdf_data import SceneConfig, SceneGenerator
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.robot.chain import load_chain
from toolaware_core.workcell.schema import Workcell


@dataclass(frozen=True)
class TrainConfig:
    """Budget of the learned-SDF training."""

    scenes: int = 2000
    """Training scenes generated up front."""
    val_scenes: int = 100
    """Held-out scenes for the validation error."""
    steps: int = 3000
    """Optimizer steps."""
    batch: int = 32
    """Scenes per step."""
    queries: int = 256
    """Query points per scene per step (drawn from the scene's labelled points)."""
    lr: float = 1e-3
    """Adam learning rate (cosine-decayed to 5 %)."""
    eikonal_weight: float = 0.05
    """Weight of the eikonal regularizer."""
    seed: int = 0
    """Seed of scenes and initialization."""
    device: str = "cpu"
    """``cpu`` or ``cuda``."""


def _subsample(
    data: dict[str, torch.Tensor], idx: torch.Tensor, q: int, gen: torch.Generator
) -> dict[str, torch.Tensor]:
    n_q = data["queries"].shape[1]
    j = torch.randint(0, n_q, (len(idx), q), generator=gen)
    rows = idx[:, None]
    return {
        "voxels": data["voxels"][idx],
        "q": data["q"][idx],
        "queries": data["queries"][rows, j],
        "sdf": data["sdf"][rows, j],
    }


def _val_error(net: LsdfNet, val: dict[str, torch.Tensor]) -> dict[str, float]:
    with torch.no_grad():
        d = net(val["voxels"], val["q"], val["queries"])
    err = (d - val["sdf"]).abs()
    near = val["sdf"] < 0.1
    return {
        "val_mae_m": float(err.mean()),
        "val_mae_near_m": float(err[near].mean()) if bool(near.any()) else float("nan"),
        "val_sign_acc_near": float(((d < 0) == (val["sdf"] < 0))[near].float().mean())
        if bool(near.any())
        else float("nan"),
    }


def train_lsdf(
    workcell: Workcell,
    out: Path,
    cfg: TrainConfig | None = None,
    net_cfg: LsdfConfig | None = None,
    scene_cfg: SceneConfig | None = None,
    command: str = "",
    progress: Callable[[int, dict[str, float]], None] | None = None,
) -> dict[str, Any]:
    """Generate scenes, train, save to ``out``; returns the metrics (first and last loss, validation)."""
    cfg = cfg or TrainConfig()
    torch.manual_seed(cfg.seed)
    chain = load_chain(workcell)
    t0 = time.perf_counter()
    gen = SceneGenerator(workcell, chain, scene_cfg, seed=cfg.seed)
    data = gen.batch(cfg.scenes)
    val = SceneGenerator(workcell, chain, scene_cfg, seed=cfg.seed + 10_000).batch(cfg.val_scenes)
    t_data = time.perf_counter() - t0
    ws = workcell.workspace
    net = LsdfNet(workcell.grid_shape, chain.nq, make_transform(ws.pose.xyz, ws.pose.rpy), ws.size, net_cfg)  # type: ignore[arg-type]
    net.to(cfg.device)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps, eta_min=cfg.lr * 0.05)
    g = torch.Generator().manual_seed(cfg.seed)
    losses: list[float] = []
    metrics0 = _val_error(net, val)
    t1 = time.perf_counter()
    for step in range(cfg.steps):
        idx = torch.randint(0, cfg.scenes, (cfg.batch,), generator=g)
        b = {k: v.to(cfg.device) for k, v in _subsample(data, idx, cfg.queries, g).items()}
        loss, parts = lsdf_loss(net, b, cfg.eikonal_weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if progress is not None and (step % 100 == 0 or step == cfg.steps - 1):
            progress(step, {"loss": float(loss), **parts})
    net.cpu().eval()
    k = max(1, min(100, cfg.steps // 10))
    metrics = {
        "loss_first": float(np.mean(losses[:k])),
        "loss_last": float(np.mean(losses[-k:])),
        "val_before": metrics0,
        **_val_error(net, val),
        "scenes": cfg.scenes,
        "steps": cfg.steps,
        "data_s": t_data,
        "train_s": time.perf_counter() - t1,
    }
    save_lsdf(out, net, workcell, metrics, command)
    return metrics
