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
import time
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
    table2_teacher: bool = False
    """Add the privileged teacher's row to Table II (ground truth: a reference, not a method)."""
    compute: bool = True
    """Run the compute measurements."""
    compute_ticks: int = 30
    """Ticks per method in the compute measurement."""
    seed0: int = 0
    """First seed."""
    workers: int = 1
    """Worker processes for the Table I and grid trials (1: serial, in this process)."""
    gpu_workers: int = 4
    """With ``device`` cuda: MPPI trials in flight at most while CPU trials remain."""
    device: str = "cpu"
    """Device of MPPI (``cpu``, ``cuda`` or ``auto``); the other methods run on the CPU."""
    compact: bool = False
    """Write only ``paper_bench.json``, ``report.md`` and three PNGs (no ``trials/*.npz``)."""
    quiet: bool = False
    """No progress bars."""
    table1_budget_s: float | None = None
    """Start no Table I trial after this many seconds (None: run them all); the table then holds the
    first seeds of every method (trials are dispatched seed-major) and the notes say so."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form notes copied into the JSON."""


def _paths(wc_path: Path, cfg: PaperBenchConfig) -> tuple[Path, Path]:
    from toolaware_core.workcell.summary import REPO_ROOT

    models = REPO_ROOT / "models"
    bundle = Path(cfg.bundle) if cfg.bundle else models / f"{wc_path.stem}.pt"
    lsdf = Path(cfg.lsdf) if cfg.lsdf else models / f"lsdf_{wc_path.stem}.pt"
    return bundle, lsdf


def _options(
    method: str, cfg: PaperBenchConfig, bundle: Path, lsdf: Path, samples: int, device: str = "cpu"
) -> dict[str, Any]:
    from toolaware_core.control.mppi import MppiConfig

    opts: dict[str, Any] = {}
    if method.endswith("mppi"):
        opts["mppi"] = MppiConfig(num_samples=samples)
        opts["device"] = device
    if method.startswith("lsdf"):
        opts["lsdf_path"] = str(lsdf)
    if method.startswith("ours") and bundle.is_file():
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

    from toolaware_core.baselines.hull import HULL_BACKEND
    from toolaware_core.eval.parallel import resolve_device
    from toolaware_core.eval.report import write_report

    cfg = cfg or PaperBenchConfig()
    device = resolve_device(cfg.device)
    out.mkdir(parents=True, exist_ok=True)
    bundle, lsdf = _paths(workcell_path, cfg)
    opts = {m: _options(m, cfg, bundle, lsdf, cfg.mppi_samples, device) for m in cfg.methods}
    gpu = torch.cuda.get_device_name() if device == "cuda" else None
    par = {
        "workers": cfg.workers,
        "gpu_workers": cfg.gpu_workers if device == "cuda" else 0,
        "device": device,
    }
    result: dict[str, Any] = {
        "command": command,
        "workcell": str(workcell_path),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores"
        + (f", {gpu}" if gpu else "")
        + f", torch {torch.__version__}, {cfg.workers} worker(s) x 1 torch thread",
        "parallel": par,
        "hull_backend": HULL_BACKEND,
        "ours_bundle": str(bundle) if bundle.is_file() else None,
        "lsdf_weights": str(lsdf) if lsdf.is_file() else None,
        "mppi_samples": cfg.mppi_samples,
        "camera_decimation": cfg.camera_decimation,
        "wall_s": {},
        "notes": {
            "table1": f"{cfg.trials} trial(s) per condition (paper: 50); MPPI with {cfg.mppi_samples} samples x "
            f"25 steps on {device}; convex hulls by {HULL_BACKEND}; "
            + (
                "ours with the trained bundle."
                if bundle.is_file()
                else "ours WITHOUT a trained bundle (untrained)."
            ),
            **cfg.extra,
        },
    }
    pool: dict[str, Any] = {"workers": cfg.workers, "gpu_workers": cfg.gpu_workers, "quiet": cfg.quiet}
    t1cfg = Table1Config(
        trials=cfg.trials,
        seed0=cfg.seed0,
        methods=cfg.methods,
        conditions=cfg.conditions,
        camera_decimation=cfg.camera_decimation,
        controller_options=opts,
        record_dir=None if cfg.compact else str(out / "trials"),
        path_every=5 if cfg.compact else 0,
    )
    t0 = time.perf_counter()
    deadline = None if cfg.table1_budget_s is None else time.monotonic() + cfg.table1_budget_s
    table1, rows = run_table1(workcell, t1cfg, progress, **pool, deadline=deadline)
    planned = len(cfg.methods) * len(cfg.conditions) * cfg.trials
    if len(rows) < planned:
        result["notes"]["table1_budget"] = (
            f"stopped by the {cfg.table1_budget_s} s Table I budget: {len(rows)} of {planned} trials ran "
            "(seed-major, so every row has the first seeds; see trials_per_condition)"
        )
    result["wall_s"]["table1"] = round(time.perf_counter() - t0, 1)
    result["table1"] = table1
    trial_dicts = rows_as_dicts(rows)
    first = {}
    for r in trial_dicts:
        tr = r.pop("trace")
        if tr is not None:
            first[f"{r['method']}_{r['condition']}"] = tr
    result["table1_trials"] = trial_dicts
    if first:
        result["table1_first_trials"] = first
    if cfg.table2_episodes > 0:
        from toolaware_core.eval.table2 import run_table2

        result["table2"] = run_table2(workcell, bundle, cfg.table2_episodes, teacher=cfg.table2_teacher)
    else:
        result["table2"] = {"available": False, "reason": "skipped (--table2-episodes 0)"}
    if cfg.grid:
        from toolaware_core.eval.tracking_grid import GRID_CONTROLLERS, GridConfig, run_tracking_grid

        t0 = time.perf_counter()
        gs = cfg.grid_mppi_samples or cfg.mppi_samples
        ctrls: dict[str, tuple[str, dict[str, Any]]] = {}
        for k, (name, o) in GRID_CONTROLLERS.items():
            extra = _options("ours" if name == "ours" else "gt+mppi", cfg, bundle, lsdf, gs, device)
            ctrls[k] = (name, {**o, **extra})
        result["tracking_grid"] = run_tracking_grid(
            workcell,
            GridConfig(
                controllers=ctrls, max_points=cfg.grid_points, camera_decimation=cfg.camera_decimation
            ),
            progress,
            **pool,
        )
        result["tracking_grid"]["mppi_samples"] = gs
        result["wall_s"]["tracking_grid"] = round(time.perf_counter() - t0, 1)
    if cfg.compute:
        from toolaware_core.eval.compute import mppi_step_latency, run_compute

        t0 = time.perf_counter()
        methods: dict[str, tuple[str, dict[str, Any]]] = {}
        for m in cfg.methods:
            child: dict[str, Any] = {}
            if m.endswith("mppi"):
                child["mppi_samples"] = cfg.mppi_samples
                child["device"] = device
            if m.startswith("lsdf"):
                child["lsdf_path"] = str(lsdf)
            if m.startswith("ours") and bundle.is_file():
                child["bundle"] = str(bundle)
            methods[m] = (m.replace("+", "-"), child)
        if progress is not None:
            progress(f"compute: {len(methods) + 1} subprocesses of {cfg.compute_ticks} ticks")
        result["compute"] = run_compute(
            str(workcell_path), methods, ticks=cfg.compute_ticks, camera_decimation=cfg.camera_decimation,
            parallel=max(1, min(cfg.workers, (os.cpu_count() or 2) // 2, len(methods) + 1)),  # idle cores
        )  # fmt: skip
        result["compute"]["mppi_step_cpu_4000"] = mppi_step_latency(workcell, 4000, ticks=3)
        if device == "cuda":
            result["compute"]["mppi_step_cuda_4000"] = mppi_step_latency(
                workcell, 4000, ticks=20, device="cuda"
            )
        result["wall_s"]["compute"] = round(time.perf_counter() - t0, 1)
    (out / "paper_bench.json").write_text(json.dumps(result, indent=2, default=str))
    write_report(result, out, compact=cfg.compact)
    return result
