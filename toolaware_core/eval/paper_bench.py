"""``toolaware bench paper``: the paper's experiments side by side, in one run.

Runs Table I (:mod:`toolaware_core.eval.table1`), Table II (:mod:`toolaware_core.eval.table2`), the
tracking-error grid (:mod:`toolaware_core.eval.tracking_grid`) and the compute figures
(:mod:`toolaware_core.eval.compute`), then writes ``paper_bench.json``, ``report.md`` and the PNG plots
(:mod:`toolaware_core.eval.report`) into one folder.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolaware_core.eval.table1 import METHODS, Table1Config, rows_as_dicts, run_table1
from toolaware_core.workcell.schema import Workcell


@dataclass(frozen=True)
class PaperBenchConfig:
    """What to run."""

    trials: int = 50
    """Table I trials per condition and method (paper: 50)."""
    methods: tuple[str, ...] = METHODS
    """Table I rows."""
    conditions: tuple[str, ...] = ("static", "0.2", "0.4")
    """Table I columns."""
    mppi_samples: int = 4000
    """MPPI samples per tick in the closed-loop runs (paper: 4,000)."""
    bundle: str | None = None
    """Bundle of ``ours`` (default ``models/<workcell stem>.pt``)."""
    lsdf: str | None = None
    """Learned-SDF weights (default ``models/lsdf_<workcell stem>.pt``)."""
    camera_decimation: int = 2
    """Camera pixel decimation in the closed-loop runs."""
    grid: bool = True
    """Run the tracking-error grid."""
    grid_points: int | None = None
    """At most this many grid targets (None: the whole plane)."""
    grid_mppi_samples: int | None = None
    """MPPI samples in the grid (None: ``mppi_samples``)."""
    table2_episodes: int = 0
    """Table II episodes per mode (0 skips Table II)."""
    compute: bool = True
    """Run the compute measurements."""
    compute_ticks: int = 30
    """Ticks per method in the compute measurement."""
    seed0: int = 0
    """First seed."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form notes copied into the JSON."""


def _paths(wc_path: Path, cfg: PaperBenchConfig) -> tuple[Path, Path]:
    from toolaware_core.workcell.summary import REPO_ROOT

    models = REPO_ROOT / "models"
    bundle = Path(cfg.bundle) if cfg.bundle else models / f"{wc_path.stem}.pt"
    lsdf = Path(cfg.lsdf) if cfg.lsdf else models / f"lsdf_{wc_path.stem}.pt"
    return bundle, lsdf


def _options(method: str, cfg: PaperBenchConfig, bundle: Path, lsdf: Path, samples: int) -> dict[str, Any]:
    from toolaware_core.control.mppi import MppiConfig

    opts: dict[str, Any] = {}
    if method.endswith("mppi"):
        opts["mppi"] = MppiConfig(num_samples=samples)
    if method.startswith("lsdf"):
        opts["lsdf_path"] = str(lsdf)
    if method == "ours" and bundle.is_file():
        opts["bundle"] = str(bundle)
    return opts


def run_paper_bench(
    workcell: Workcell,
    workcell_path: Path,
    out: Path,
    cfg: PaperBenchConfig | None = None,
    command: str = "",
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run everything configured; write JSON, report and plots into ``out``; return the JSON dict."""
    import torch

    from toolaware_core.eval.report import write_report

    cfg = cfg or PaperBenchConfig()
    out.mkdir(parents=True, exist_ok=True)
    bundle, lsdf = _paths(workcell_path, cfg)
    opts = {m: _options(m, cfg, bundle, lsdf, cfg.mppi_samples) for m in cfg.methods}
    result: dict[str, Any] = {
        "command": command,
        "workcell": str(workcell_path),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, "
        f"torch {torch.__version__}, {torch.get_num_threads()} torch thread(s)",
        "ours_bundle": str(bundle) if bundle.is_file() else None,
        "lsdf_weights": str(lsdf) if lsdf.is_file() else None,
        "mppi_samples": cfg.mppi_samples,
        "notes": {
            "table1": f"{cfg.trials} trial(s) per condition (paper: 50); MPPI with {cfg.mppi_samples} samples x 25 steps; "
            + (
                "ours with the trained bundle."
                if bundle.is_file()
                else "ours WITHOUT a trained bundle (untrained)."
            ),
            **cfg.extra,
        },
    }
    t1cfg = Table1Config(
        trials=cfg.trials,
        seed0=cfg.seed0,
        methods=cfg.methods,
        conditions=cfg.conditions,
        camera_decimation=cfg.camera_decimation,
        controller_options=opts,
        record_dir=str(out / "trials"),
    )
    table1, rows = run_table1(workcell, t1cfg, progress)
    result["table1"] = table1
    result["table1_trials"] = rows_as_dicts(rows)
    if cfg.table2_episodes > 0:
        from toolaware_core.eval.table2 import run_table2

        result["table2"] = run_table2(workcell, bundle, cfg.table2_episodes)
    else:
        result["table2"] = {"available": False, "reason": "skipped (--table2-episodes 0)"}
    if cfg.grid:
        from toolaware_core.eval.tracking_grid import GRID_CONTROLLERS, GridConfig, run_tracking_grid

        gs = cfg.grid_mppi_samples or cfg.mppi_samples
        ctrls: dict[str, tuple[str, dict[str, Any]]] = {}
        for k, (name, o) in GRID_CONTROLLERS.items():
            extra = _options("ours" if name == "ours" else "gt+mppi", cfg, bundle, lsdf, gs)
            ctrls[k] = (name, {**o, **extra})
        result["tracking_grid"] = run_tracking_grid(
            workcell,
            GridConfig(
                controllers=ctrls, max_points=cfg.grid_points, camera_decimation=cfg.camera_decimation
            ),
            progress,
        )
        result["tracking_grid"]["mppi_samples"] = gs
    if cfg.compute:
        from toolaware_core.eval.compute import mppi_step_latency, run_compute

        methods: dict[str, tuple[str, dict[str, Any]]] = {}
        for m in cfg.methods:
            child: dict[str, Any] = {}
            if m.endswith("mppi"):
                child["mppi_samples"] = cfg.mppi_samples
            if m.startswith("lsdf"):
                child["lsdf_path"] = str(lsdf)
            if m == "ours" and bundle.is_file():
                child["bundle"] = str(bundle)
            methods[m] = (m.replace("+", "-"), child)
        result["compute"] = run_compute(
            str(workcell_path), methods, ticks=cfg.compute_ticks, camera_decimation=cfg.camera_decimation
        )
        result["compute"]["mppi_step_cpu_4000"] = mppi_step_latency(workcell, 4000, ticks=3)
    (out / "paper_bench.json").write_text(json.dumps(result, indent=2, default=str))
    write_report(result, out)
    return result
