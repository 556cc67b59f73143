"""A picture of one training scene: point cloud, input voxels and label voxels (matplotlib, PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolaware_core.workcell.schema import Workcell
from toolaware_core.world.config import WorldConfig
from toolaware_core.world.world import BatchedWorld


def world_snapshot(
    wc: Workcell, out_dir: Path, seed: int = 0, env: int | None = None, steps: int = 0
) -> Path:
    """Draw one env of a fresh 8-env world after ``steps`` nominal-controller ticks; returns the PNG path.

    ``env`` None picks the env with the most obstacles.

    Panels: the noisy point cloud (world frame, coloured by height), the input voxels (occupancy of
    that cloud, robot and tool included), the labels (obstacle/table occupancy in red, cells the
    camera sees in translucent blue).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    world = BatchedWorld(wc, max(8, (env or 0) + 1), seed=seed, config=WorldConfig(target_pool=256))
    obs = world.reset(seed)
    if env is None:
        env = int(world.obst_on.sum(-1).argmax())
    for _ in range(steps):
        obs = world.step(world.nominal_action()).obs
    pts = world.point_cloud(env).cpu().numpy()
    vox = world.voxels.reshape(-1, *world.grid_shape)[env].cpu().numpy() > 0
    lab = world.labels
    occ = lab.occupancy[env].cpu().numpy()
    vis = lab.visible[env].cpu().numpy()
    ws = wc.workspace
    lo = np.asarray(ws.pose.xyz) - np.asarray(ws.size) / 2
    edges = [lo[i] + ws.resolution * np.arange(n + 1) for i, n in enumerate(world.grid_shape)]
    X, Y, Z = np.meshgrid(*edges, indexing="ij")
    fig = plt.figure(figsize=(16, 5.5))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    inside = np.all((pts >= lo) & (pts <= lo + np.asarray(ws.size)), axis=1)
    p = pts[inside]
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=p[:, 2], s=1, cmap="viridis")
    ax.set_title(f"point cloud ({len(pts)} returns, {int(inside.sum())} in the workspace)")
    ax2 = fig.add_subplot(1, 3, 2, projection="3d")
    ax2.voxels(X, Y, Z, vox, facecolors="#4a90d9", edgecolor="k", linewidth=0.2)
    ax2.set_title(f"input voxels ({int(vox.sum())} occupied)")
    ax3 = fig.add_subplot(1, 3, 3, projection="3d")
    colors = np.empty(occ.shape, dtype=object)
    colors[vis] = "#4a90d922"
    colors[occ] = "#d0021b"
    ax3.voxels(X, Y, Z, occ | vis, facecolors=colors, edgecolor=None)
    mode = "protective" if float(obs.mode[env]) > 0.5 else "engage"
    ax3.set_title(f"labels: occupancy ({int(occ.sum())}, red), visible ({int(vis.sum())}, blue)")
    for a in (ax, ax2, ax3):
        a.set_xlim(lo[0], lo[0] + ws.size[0])
        a.set_ylim(lo[1], lo[1] + ws.size[1])
        a.set_zlim(lo[2], lo[2] + ws.size[2])
        a.set_box_aspect(ws.size)
        a.set_xlabel("x [m]")
        a.set_ylabel("y [m]")
        a.view_init(elev=25, azim=-60)
    n_obst = int(world.obst_on[env].sum())
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.suptitle(f"{wc.name}: env {env}, seed {seed}, {n_obst} obstacles, mode {mode}, step {steps}")
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"world_snapshot_seed{seed}_env{env}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
