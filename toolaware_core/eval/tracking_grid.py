"""Tracking-error grid (paper, Validation of the Control Strategy): targets on a yz plane at x = 0.5 m.

Targets lie every ``spacing`` (0.1 m) on the plane x = ``x`` of the robot base frame, inside the
workcell's target box, with the home flange orientation. One static obstacle stands on the plane.
For each target and controller a lock-step MuJoCo trial starts at the home configuration and runs
``duration_s``; the tracking error is the flange's distance to the target at the end [m].
Targets closer than ``clearance`` to the obstacle (the paper's free-space criterion, ESDF > 0.1 m,
with the tool's reach added) are N/A (``None``), as in the paper's figure.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from toolaware_core.workcell.schema import Workcell

GRID_CONTROLLERS: dict[str, tuple[str, dict[str, Any]]] = {
    "ours": ("ours", {}),
    "rl_only": ("ours", {"critic_threshold": 0.0}),  # V < 0 never holds: always the policy branch
    "mppi": ("gt-mppi", {}),
}
"""Grid columns -> (registry name, options)."""


@dataclass(frozen=True)
class GridConfig:
    """Where the grid lies and how each point is run."""

    x: float = 0.5
    """Plane of the targets, base frame [m]."""
    spacing: float = 0.1
    """Target spacing in y and z [m]."""
    duration_s: float = 3.0
    """Trial length per target [s]."""
    obstacle_centre: tuple[float, float, float] = (0.5, 0.15, 0.15)
    """Centre of the static box obstacle, world frame [m]."""
    obstacle_size: tuple[float, float, float] = (0.12, 0.12, 0.3)
    """Edge lengths of the obstacle [m]."""
    clearance: float = 0.1
    """Targets within this of the obstacle are N/A [m] (the tool's length is added)."""
    controllers: dict[str, tuple[str, dict[str, Any]]] = field(default_factory=lambda: dict(GRID_CONTROLLERS))
    """Columns to run."""
    camera_decimation: int = 2
    """Camera pixel decimation."""
    max_points: int | None = None
    """Use at most this many targets (evenly spread), for smoke runs."""


def grid_targets(wc: Workcell, cfg: GridConfig) -> tuple[np.ndarray, np.ndarray]:
    """The y (ny,) and z (nz,) coordinates of the grid, within the target box, base frame [m]."""
    lo, hi = np.asarray(wc.targets.position_min), np.asarray(wc.targets.position_max)
    ys = np.round(np.arange(np.ceil(lo[1] / cfg.spacing), np.floor(hi[1] / cfg.spacing) + 1) * cfg.spacing, 6)
    zs = np.round(np.arange(np.ceil(lo[2] / cfg.spacing), np.floor(hi[2] / cfg.spacing) + 1) * cfg.spacing, 6)
    return ys, zs


@dataclass(frozen=True)
class GridTrial:
    """One grid target of one controller, the unit of work of the parallel runner (picklable)."""

    column: str
    """Grid column (``ours``, ``rl_only``, ``mppi``)."""
    controller: str
    """Registry name."""
    options: dict[str, Any]
    """Registry options."""
    iz: int
    """Row of the target (z index)."""
    iy: int
    """Column of the target (y index)."""
    cfg: GridConfig
    """The grid (plane, obstacle, duration)."""
    gpu: bool = False
    """The controller runs on CUDA."""

    def label(self) -> str:
        """``grid <column> (iz, iy)``."""
        return f"grid {self.column} ({self.iz}, {self.iy})"

    def run(self, workcell: Workcell) -> tuple[float, str]:
        """(final flange error [m], outcome) of the 3 s lock-step trial from home."""
        from toolaware_core.robot.chain import load_chain
        from toolaware_core.sim.loop import run_trial
        from toolaware_core.sim.obstacles import ScriptedObstacle
        from toolaware_core.sim.scenarios import Scenario, ScenarioCommand

        cfg = self.cfg
        chain = load_chain(workcell)
        R_home = chain.link_pose(chain.q_home, chain.ee_frame)[:3, :3]
        ys, zs = grid_targets(workcell, cfg)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R_home, (cfg.x, ys[self.iy], zs[self.iz])

        def schedule(t: float, T_base_ee: np.ndarray) -> ScenarioCommand:
            return ScenarioCommand(T, "protective", "track", False)

        obstacle = ScriptedObstacle("box", cfg.obstacle_size, cfg.obstacle_centre)
        sc = Scenario("tracking", 0, (obstacle,), cfg.duration_s, chain.q_home.copy(), schedule)
        res = run_trial(
            workcell, sc, self.controller, 0, controller_options=self.options,
            camera_decimation=cfg.camera_decimation,
        )  # fmt: skip
        return float(res.final_pos_err), res.outcome


def grid_units(wc: Workcell, cfg: GridConfig) -> list[GridTrial]:
    """Every (column, target) trial, targets near the obstacle (N/A) left out."""
    import torch

    from toolaware_core.baselines.shapes import Primitive, primitive_sdf
    from toolaware_core.geometry.transforms import make_transform
    from toolaware_core.robot.chain import load_chain

    chain = load_chain(wc)
    ys, zs = grid_targets(wc, cfg)
    box = Primitive("box", make_transform(cfg.obstacle_centre, (0, 0, 0)), cfg.obstacle_size)
    tool = wc.tool.default
    reach = tool.offset[2] + tool.size[2] / 2
    Twb = chain.T_world_base
    points = [(iz, iy) for iz in range(len(zs)) for iy in range(len(ys))]
    if cfg.max_points is not None and len(points) > cfg.max_points:
        points = [points[i] for i in np.linspace(0, len(points) - 1, cfg.max_points).round().astype(int)]
    free = []
    for iz, iy in points:
        p_world = Twb[:3, :3] @ np.array([cfg.x, ys[iy], zs[iz]]) + Twb[:3, 3]
        # the flange and the tool hanging below it must both be clear of the obstacle
        probe = torch.as_tensor(np.stack([p_world, p_world - [0.0, 0.0, reach]]))
        if float(primitive_sdf(box, probe).min()) >= cfg.clearance:
            free.append((iz, iy))
    units = []
    for col, (name, opts) in cfg.controllers.items():
        gpu = str(opts.get("device", "cpu")).startswith("cuda")
        units += [GridTrial(col, name, opts, iz, iy, cfg, gpu) for iz, iy in free]
    return units


def run_tracking_grid(
    wc: Workcell,
    cfg: GridConfig | None = None,
    progress: Callable[[str], None] | None = None,
    *,
    workers: int = 1,
    gpu_workers: int = 1,
    quiet: bool = True,
) -> dict[str, Any]:
    """Errors per controller as (nz, ny) nested lists [m] (None = N/A), with the axes.

    ``workers`` > 1 runs the targets in that many processes (same numbers as the serial run).
    """
    from toolaware_core.eval.parallel import run_units

    cfg = cfg or GridConfig()
    ys, zs = grid_targets(wc, cfg)
    units = grid_units(wc, cfg)

    def done(u: GridTrial, r: tuple[float, str]) -> str:
        msg = f"grid {u.column} y={ys[u.iy]:+.2f} z={zs[u.iz]:.2f}: {r[0] * 1e3:.2f} mm {r[1]}"
        if progress is not None:
            progress(msg)
        return msg

    res = run_units(wc, units, workers, gpu_workers, desc="grid", quiet=quiet, on_result=done)
    out: dict[str, Any] = {
        "x": cfg.x,
        "y": ys.tolist(),
        "z": zs.tolist(),
        "spacing": cfg.spacing,
        "errors": {},
        "obstacle": {"centre": list(cfg.obstacle_centre), "size": list(cfg.obstacle_size)},
    }
    for col in cfg.controllers:
        err: list[list[float | None]] = [[None] * len(ys) for _ in zs]
        for u, (e, outcome) in zip(units, res):
            if u.column == col:
                err[u.iz][u.iy] = None if outcome == "collision" else e
        vals = [e for row in err for e in row if e is not None]
        out["errors"][col] = err
        out.setdefault("summary", {})[col] = {
            "median_mm": float(np.median(vals) * 1e3) if vals else None,
            "max_mm": float(np.max(vals) * 1e3) if vals else None,
            "points": len(vals),
        }
    return out
