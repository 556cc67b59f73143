"""Markdown report and PNG plots of ``toolaware bench paper``.

Tables are laid out like the paper's (Table I: perception / control rows, static success and
collision, collision at 0.2 and 0.4 m/s; Table II: representation rows, both modes), with the
paper's numbers beside ours. Plots: tracking-error heat maps (one per controller), end-effector
trajectories of the first trial of every method and condition, critic traces of ``ours``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from toolaware_core.eval.table1 import METHODS, PAPER_TABLE1
from toolaware_core.eval.table2 import PAPER_TABLE2

_ROW_NAMES = {
    "gt+apf": ("GT pose", "APF"),
    "gt+mppi": ("GT pose", "MPPI"),
    "hull+apf": ("Convex hull", "APF"),
    "hull+mppi": ("Convex hull", "MPPI"),
    "lsdf+apf": ("Learned SDF", "APF"),
    "lsdf+mppi": ("Learned SDF", "MPPI"),
    "ours": ("Ours (occupancy grid)", "RL"),
}


def _f(v: Any, nd: int = 0) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}"


def table1_markdown(table1: dict[str, Any]) -> str:
    """Table I as markdown, measured (paper in parentheses)."""
    lines = [
        "| Perception | Control | Static Succ. | Static Coll. | 0.2 m/s Coll. | 0.4 m/s Coll. | trials |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for key in [m for m in METHODS if m in table1] + [m for m in table1 if m not in METHODS]:
        e = table1[key]
        p = PAPER_TABLE1.get(key, (None, None, None, None))
        cells = [
            f"{_f(e.get(k))} ({_f(pv)})"
            for k, pv in zip(("static_success", "static_collision", "collision_0.2", "collision_0.4"), p)
        ]
        per, ctl = _ROW_NAMES.get(key, (key, ""))
        lines.append(f"| {per} | {ctl} | " + " | ".join(cells) + f" | {e.get('trials', 0)} |")
    return "\n".join(lines)


def table2_markdown(table2: dict[str, Any]) -> str:
    """Table II as markdown (paper in parentheses), or the reason it is missing."""
    if not table2.get("available"):
        return f"Not measured: {table2.get('reason', 'unavailable')}."
    names = {"end_to_end": "End-to-End", "autoencoder": "Autoencoder (AE)", "mapping_ae": "Mapping + AE",
             "ours": "Ours", "rl_only": "RL only", "ik_only": "IK only"}  # fmt: skip
    keys = (
        "protective_success",
        "protective_collision",
        "protective_tool",
        "engage_success",
        "engage_collision",
    )
    lines = [
        "| Method | Prot. Succ. | Prot. Coll. | Prot. Tool Coll. | Engage Succ. | Engage Coll. |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for k, row in table2["rows"].items():
        paper = PAPER_TABLE2.get(k, {})
        if not row.get("trained"):
            lines.append(
                f"| {names.get(k, k)} | " + " | ".join(f"- ({_f(paper.get(c), 2)})" for c in keys) + " |"
            )
            continue
        lines.append(
            f"| {names.get(k, k)} | "
            + " | ".join(f"{_f(row.get(c), 2)} ({_f(paper.get(c), 2)})" for c in keys)
            + " |"
        )
    return "\n".join(lines)


def compute_markdown(compute: dict[str, Any]) -> str:
    """Latency / memory table."""
    lines = [
        f"Protocol: {compute.get('protocol', '')}.",
        "",
        "| Method | p50 [ms] | p99 [ms] | peak RSS [MB] | over `ik` [MB] |",
        "| --- | --- | --- | --- | --- |",
    ]
    ref = compute.get("reference_ik", {})
    lines.append(
        f"| ik (reference) | {_f(ref.get('latency_ms_p50'), 2)} | {_f(ref.get('latency_ms_p99'), 2)} "
        f"| {_f(ref.get('peak_rss_mb'))} | 0 |"
    )
    for k, v in compute.get("methods", {}).items():
        if "error" in v:
            lines.append(f"| {k} | error: {v['error']} | | | |")
            continue
        lines.append(
            f"| {k} | {_f(v['latency_ms_p50'], 1)} | {_f(v['latency_ms_p99'], 1)} | {_f(v['peak_rss_mb'])} "
            f"| {_f(v['rss_over_ik_mb'])} |"
        )
    for k, v in compute.items():
        if k.startswith("mppi_step"):
            lines.append(f"\nMPPI planning step ({k}): {v}")
    return "\n".join(lines)


def grid_markdown(grid: dict[str, Any]) -> str:
    """Summary of the tracking-error grid."""
    lines = [
        "| Controller | median error [mm] | max error [mm] | targets (N/A excluded) |",
        "| --- | --- | --- | --- |",
    ]
    for k, s in grid.get("summary", {}).items():
        lines.append(f"| {k} | {_f(s['median_mm'], 3)} | {_f(s['max_mm'], 3)} | {s['points']} |")
    return "\n".join(lines)


def plot_grid(grid: dict[str, Any], out: Path) -> list[Path]:
    """One heat map per controller: log10 tracking error [mm] on the yz plane (N/A blank)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    ys, zs = np.asarray(grid["y"]), np.asarray(grid["z"])
    for name, err in grid.get("errors", {}).items():
        a = np.array([[np.nan if e is None else e * 1e3 for e in row] for row in err], float)
        fig, ax = plt.subplots(figsize=(5, 3))
        with np.errstate(divide="ignore"):
            im = ax.imshow(np.log10(np.maximum(a, 1e-6)), origin="lower", cmap="viridis",
                           extent=(ys[0] - 0.05, ys[-1] + 0.05, zs[0] - 0.05, zs[-1] + 0.05))  # fmt: skip
        fig.colorbar(im, ax=ax, label="log10 error [mm]")
        ax.set_xlabel("y [m]")
        ax.set_ylabel("z [m]")
        ax.set_title(f"tracking error, {name} (x = {grid['x']} m)")
        p = out / f"grid_{name}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def plot_trajectories(record_dir: Path, out: Path) -> list[Path]:
    """EE paths (top view, y vs x) of every recorded trial, one figure per condition."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for cond in ("static", "0.2", "0.4"):
        files = sorted(record_dir.glob(f"*_{cond}.npz"))
        if not files:
            continue
        fig, ax = plt.subplots(figsize=(5, 4))
        for f in files:
            d = np.load(f)
            p = d["p_world_ee"]
            ax.plot(p[:, 1], p[:, 0], label=f.stem.rsplit("_", 1)[0].replace("_", "+", 1))
            hit = np.nonzero(d["collision"])[0]
            if hit.size:
                ax.plot(p[hit[0], 1], p[hit[0], 0], "kx")
        ax.set_xlabel("y [m]")
        ax.set_ylabel("x [m]")
        ax.set_title(f"EE paths, {cond} (x: first collision)")
        ax.legend(fontsize=7)
        pth = out / f"trajectories_{cond}.png"
        fig.tight_layout()
        fig.savefig(pth, dpi=100)
        plt.close(fig)
        paths.append(pth)
    return paths


def plot_critic(record_dir: Path, out: Path) -> list[Path]:
    """V_body, V_tool and the switch threshold over time for ``ours`` in every condition."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = sorted(record_dir.glob("ours_*.npz"))
    if not files:
        return []
    fig, axes = plt.subplots(len(files), 1, figsize=(6, 2.2 * len(files)), squeeze=False)
    for ax, f in zip(axes[:, 0], files):
        d = np.load(f)
        ax.plot(d["t"], d["v_body"], label="V_body")
        ax.plot(d["t"], d["v_tool"], label="V_tool")
        ax.axhline(0.8, color="k", lw=0.8, ls="--", label="threshold")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(f.stem)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    p = out / "critic_traces.png"
    fig.tight_layout()
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return [p]


def write_report(result: dict[str, Any], out: Path) -> Path:
    """``report.md`` (and the plots it links) in ``out``."""
    plots: list[Path] = []
    rec = out / "trials"
    if rec.is_dir():
        plots += plot_trajectories(rec, out) + plot_critic(rec, out)
    if "tracking_grid" in result and result["tracking_grid"].get("errors"):
        plots += plot_grid(result["tracking_grid"], out)
    md = [
        "# Toolaware: the paper's experiments side by side",
        "",
        f"Command: `{result.get('command', '')}`  ",
        f"Machine: {result.get('machine', '')}; measured {result.get('date', '')}.",
        "",
        "## Table I: dynamic obstacles (MuJoCo, lock-step), measured (paper) [%]",
        "",
        table1_markdown(result.get("table1", {})),
        "",
        result.get("notes", {}).get("table1", ""),
        "",
        "## Table II: scene representations (batched world), measured (paper) [%]",
        "",
        table2_markdown(result.get("table2", {})),
        "",
        "## Tracking error on the yz plane",
        "",
        grid_markdown(result.get("tracking_grid", {})),
        "",
        "## Compute",
        "",
        compute_markdown(result.get("compute", {})),
        "",
        "## Plots",
        "",
    ]
    md += [f"![{p.stem}]({p.name})" for p in plots]
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n")
    return path
