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
    "ours+guard": ("Ours (occupancy grid)", "RL, guarded switch"),
    "ours+guard-near": ("Ours (occupancy grid + near points)", "RL, guarded switch"),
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
             "ours": "Ours", "rl_only": "RL only", "ik_only": "IK only",
             "teacher": "Teacher (ground truth; reference, not a method)"}  # fmt: skip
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


def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend, or None where matplotlib is missing (the GPU machine)."""
    try:
        import matplotlib
    except ImportError:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _grid_image(ax: Any, fig: Any, grid: dict[str, Any], name: str, err: list[list[float | None]]) -> None:
    ys, zs = np.asarray(grid["y"]), np.asarray(grid["z"])
    a = np.array([[np.nan if e is None else e * 1e3 for e in row] for row in err], float)
    with np.errstate(divide="ignore"):
        im = ax.imshow(np.log10(np.maximum(a, 1e-6)), origin="lower", cmap="viridis",
                       extent=(ys[0] - 0.05, ys[-1] + 0.05, zs[0] - 0.05, zs[-1] + 0.05))  # fmt: skip
    fig.colorbar(im, ax=ax, label="log10 error [mm]")
    ax.set_xlabel("y [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(f"tracking error, {name} (x = {grid['x']} m)")


def plot_grid(grid: dict[str, Any], out: Path, combined: bool = False) -> list[Path]:
    """Heat maps of log10 tracking error [mm] on the yz plane (N/A blank): one per controller, or one
    figure with a panel per controller (``combined``)."""
    plt = _pyplot()
    errors = grid.get("errors", {})
    if plt is None or not errors:
        return []
    if combined:
        fig, axes = plt.subplots(1, len(errors), figsize=(5 * len(errors), 3), squeeze=False)
        for ax, (name, err) in zip(axes[0], errors.items()):
            _grid_image(ax, fig, grid, name, err)
        p = out / "grid.png"
        fig.tight_layout()
        fig.savefig(p, dpi=90)
        plt.close(fig)
        return [p]
    paths = []
    for name, err in errors.items():
        fig, ax = plt.subplots(figsize=(5, 3))
        _grid_image(ax, fig, grid, name, err)
        p = out / f"grid_{name}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def _traces_from_records(record_dir: Path) -> dict[str, dict[str, Any]]:
    """``<method>_<condition>`` -> trace (as ``table1_first_trials``) from the recorded npz files."""
    out: dict[str, dict[str, Any]] = {}
    for f in sorted(record_dir.glob("*.npz")):
        d = np.load(f)
        method, cond = f.stem.rsplit("_", 1)
        hit = np.nonzero(d["collision"])[0]
        out[f"{method.replace('_', '+', 1)}_{cond}"] = {
            "t": d["t"], "p_world_ee": d["p_world_ee"], "v_body": d["v_body"], "v_tool": d["v_tool"],
            "p_collision": d["p_world_ee"][hit[0]] if hit.size else None,
        }  # fmt: skip
    return out


def _paths_axes(ax: Any, traces: dict[str, dict[str, Any]], cond: str) -> bool:
    drawn = False
    for key, tr in traces.items():
        method, c = key.rsplit("_", 1)
        if c != cond:
            continue
        p = np.asarray(tr["p_world_ee"], float)
        ax.plot(p[:, 1], p[:, 0], label=method)
        if tr.get("p_collision") is not None:
            pc = np.asarray(tr["p_collision"], float)
            ax.plot(pc[1], pc[0], "kx")
        drawn = True
    ax.set_xlabel("y [m]")
    ax.set_ylabel("x [m]")
    ax.set_title(f"EE paths, {cond} (x: first collision)")
    if drawn:
        ax.legend(fontsize=7)
    return drawn


def plot_trajectories(
    traces: dict[str, dict[str, Any]] | Path, out: Path, combined: bool = False
) -> list[Path]:
    """EE paths (top view, y vs x) of the first trial of every method: one figure per condition, or one
    figure with a panel per condition (``combined``). ``traces``: ``table1_first_trials`` or a folder of
    recorded trials."""
    plt = _pyplot()
    if isinstance(traces, Path):
        traces = _traces_from_records(traces)
    conds = [c for c in ("static", "0.2", "0.4") if any(k.endswith(f"_{c}") for k in traces)]
    if plt is None or not conds:
        return []
    if combined:
        fig, axes = plt.subplots(1, len(conds), figsize=(5 * len(conds), 4), squeeze=False)
        for ax, cond in zip(axes[0], conds):
            _paths_axes(ax, traces, cond)
        pth = out / "trajectories.png"
        fig.tight_layout()
        fig.savefig(pth, dpi=90)
        plt.close(fig)
        return [pth]
    paths = []
    for cond in conds:
        fig, ax = plt.subplots(figsize=(5, 4))
        _paths_axes(ax, traces, cond)
        pth = out / f"trajectories_{cond}.png"
        fig.tight_layout()
        fig.savefig(pth, dpi=100)
        plt.close(fig)
        paths.append(pth)
    return paths


def plot_critic(traces: dict[str, dict[str, Any]] | Path, out: Path) -> list[Path]:
    """V_body, V_tool and the switch threshold over time for ``ours`` in every condition."""
    plt = _pyplot()
    if isinstance(traces, Path):
        traces = _traces_from_records(traces)
    keys = sorted(k for k in traces if k.startswith("ours_"))
    if plt is None or not keys:
        return []
    fig, axes = plt.subplots(len(keys), 1, figsize=(6, 2.2 * len(keys)), squeeze=False)
    for ax, k in zip(axes[:, 0], keys):
        d = traces[k]
        ax.plot(d["t"], d["v_body"], label="V_body")
        ax.plot(d["t"], d["v_tool"], label="V_tool")
        ax.axhline(0.8, color="k", lw=0.8, ls="--", label="threshold")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(k)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    p = out / "critic_traces.png"
    fig.tight_layout()
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return [p]


def write_report(result: dict[str, Any], out: Path, compact: bool = False) -> Path:
    """``report.md`` (and the plots it links) in ``out``.

    The trajectory and critic plots come from ``out/trials/*.npz`` when present, else from the JSON's
    ``table1_first_trials``; ``compact`` puts every condition (every grid column) in one PNG, so the
    folder holds five files. Without matplotlib the report is written without plots (rerun
    ``toolaware bench paper --replot DIR`` where matplotlib is installed).
    """
    plots: list[Path] = []
    rec = out / "trials"
    traces: dict[str, dict[str, Any]] | Path = rec if rec.is_dir() else result.get("table1_first_trials", {})
    plots += plot_trajectories(traces, out, combined=compact) + plot_critic(traces, out)
    if "tracking_grid" in result and result["tracking_grid"].get("errors"):
        plots += plot_grid(result["tracking_grid"], out, combined=compact)
    no_plots = _pyplot() is None
    md = [
        "# Toolaware: the paper's experiments side by side",
        "",
        f"Command: `{result.get('command', '')}`  ",
        f"Machine: {result.get('machine', '')}; measured {result.get('date', '')}.  ",
        f"Wall time [s]: {result.get('wall_s', {})}; parallel: {result.get('parallel', {})}.",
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
    if no_plots:
        md.append(
            "No plots: matplotlib is not installed here (`toolaware bench paper --replot DIR` draws them)."
        )
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n")
    return path
