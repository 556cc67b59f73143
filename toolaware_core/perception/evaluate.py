"""Held-out evaluation of a perception model: occupancy IoU, robot/tool false positives, critic AUROC.

The model runs closed loop (its own prediction is the next tick's memory; with ``memory_hold`` only
where the cameras see, ``memory.next_memory``) on episodes of the batched
world driven by the nominal controller, with seeds that training never uses. Metrics (pooled over all
ticks and environments):

    iou_visible               IoU of (sigmoid(occ_logits) > 0.5) and the obstacle + table label over the
                              cells seen in the current frame;
    iou_occluded_seen         the same over cells not seen now but seen earlier in the episode (memory);
    iou_occluded_seen_last_seen
                              the same IoU for a reference memory that keeps each cell's label from the
                              last frame that saw it: what remembering alone can reach (obstacles move
                              while unseen), a ceiling for ``iou_occluded_seen`` up to prediction;
    near_arm_recall_<r> / near_arm_precision_<r>
                              recall and precision of (p > 0.5) against the label over the cells within
                              r of the body or the tool box (r = 5.5, 10, 20 cm; every cell, seen or
                              not): the obstacle cells next to the arm, which the critic's proximity
                              features and the guard read;
    robot_tool_false_positive_rate
                              share of the cells the camera reports occupied because of the robot or its
                              tool (occupied in the input grid, within half a voxel diagonal of the
                              capsules or the tool box, not obstacle in the label) predicted occupied;
    critic_auroc_body / _tool AUROC of V_body / V_tool for "a violation within the next 0.5 s (25 ticks)
                              under the nominal controller" (tool: Protective-mode ticks only, the only
                              mode where the tool constraint exists);
    inference_ms_cpu_batch1   median latency of one forward pass, batch 1, one CPU thread, of the graph the
                              runtime controller executes (FrozenPerception: the frozen batch-1 graph);
                              ``_eager``: the eager training module, for comparison.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from toolaware_core.perception.features import MODE_PROTECTIVE
from toolaware_core.perception.memory import memory_holds, next_memory
from toolaware_core.perception.metrics import auroc, calibration_bins, violation_within
from toolaware_core.perception.model import PerceptionModel
from toolaware_core.perception.motion import CellHistory, perceive
from toolaware_core.perception.near_memory import NearPointMemory
from toolaware_core.perception.self_geometry import SelfDistance
from toolaware_core.workcell import Workcell
from toolaware_core.world.world import occupancy_radius

HORIZON_TICKS = 25
"""0.5 s at 50 Hz: the horizon of the critic's evaluation label."""
NEAR_ARM_RADII_M = (0.055, 0.10, 0.20)
"""Radii [m] of the near-arm recall and precision: the 5.5 cm self-shell, and 10 and 20 cm."""
OCC_BINS = 10


@dataclass
class EvalResult:
    """Metrics and the raw series behind them."""

    metrics: dict[str, float]
    """The JSON metrics (see module docstring)."""
    v_body: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """(T, N) V_body per tick."""
    v_tool: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """(T, N) V_tool per tick."""
    label_body: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))
    """(T, N) violation-within-0.5 s label of the body constraint."""
    label_tool: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))
    """(T, N) same for the tool constraint."""
    valid_body: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))
    """(T, N) where the body label is known."""
    valid_tool: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))
    """(T, N) where the tool label is known and the mode is Protective."""
    occ_bins: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    """Occupancy reliability on visible cells: (mean predicted, observed frequency, count) per bin."""


def inference_ms_cpu_batch1(
    model: PerceptionModel,
    repeats: int = 300,
    warmup: int = 50,
    frozen: bool = False,
    warp_kinematics: bool | None = None,
    static_runtime: bool | None = None,
    inputs: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
) -> dict[str, float]:
    """Latency of one forward pass (batch 1, one CPU thread): median and p90 [ms].

    ``frozen``: time the frozen copy (:class:`FrozenPerception`, with ``warp_kinematics`` and
    ``static_runtime``) instead of the eager module. ``inputs``: (voxels, prev_occ, proprio) of one
    tick (e.g. :func:`held_out_input`); default 10 % random voxels, a uniform random memory and a zero
    proprio vector (the metric's input: a model whose cost depends on the scene, such as the path
    look-ahead's, measures more cells on it than in a held-out scene).
    """
    from toolaware_core.perception.model import FrozenPerception

    m: Any = _cpu_copy(model)
    g = model.grid_shape
    if frozen:
        m = FrozenPerception(m, warp_kinematics=warp_kinematics, static_runtime=static_runtime)
    if inputs is None:
        vox = (torch.rand(1, *g) < 0.1).float()
        mem = torch.rand(1, *g)
        pro = torch.zeros(1, model.proprio_dim)
    else:
        vox, mem, pro = (t.detach().cpu().reshape(1, *t.shape[1:]).contiguous() for t in inputs)
    lag = (torch.rand(1, vox.numel()) < 0.1).float()  # read only by a model with motion features
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.inference_mode():
            for _ in range(warmup):
                m(vox, mem, pro, lag)
            ts = []
            for _ in range(repeats):
                t = time.perf_counter()
                m(vox, mem, pro, lag)
                ts.append(time.perf_counter() - t)
    finally:
        torch.set_num_threads(threads)
    a = np.sort(np.asarray(ts)) * 1e3
    return {"median": float(np.median(a)), "p90": float(a[int(0.9 * (len(a) - 1))])}


@torch.no_grad()
def held_out_input(
    model: PerceptionModel, workcell: Workcell, envs: int = 16, ticks: int = 60, seed: int = 100_003
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(voxels, prev_occ, proprio), each with batch 1, of a held-out tick: ``envs`` held-out scenes
    (the evaluation's seed) run ``ticks`` ticks in closed loop with ``model`` under the nominal
    controller; the scene whose occupancy (predicted or remembered, off the fixtures) has the most cells
    at the end (a busy scene)."""
    from toolaware_core.perception.train import default_world_factory, world_factory_for

    m = _cpu_copy(model)
    world = world_factory_for(m, default_world_factory)(workcell, envs, "cpu", seed)
    obs = world.reset()
    mem = torch.zeros_like(obs.voxels)
    hist = CellHistory.for_model(m, envs, obs.voxels.device)
    nmem = NearPointMemory.for_model(m, envs, obs.voxels.device)
    hold = memory_holds(m)
    out = None
    for _ in range(ticks):
        out = perceive_world(m, hist, nmem, obs, mem)
        step = world.step(world.nominal_action())
        d = step.dones
        mem = torch.where(d.view(envs, 1, 1, 1), 0.0, next_memory(hold, out.occupancy(), obs.voxels, mem))
        if hist is not None:
            hist.reset(d)
        if nmem is not None:
            nmem.reset(d)
        obs = step.obs
    out = perceive_world(m, hist, nmem, obs, mem)
    busy = ((out.occupancy() > 0.5) | (mem > 0.5)).reshape(envs, -1)
    if getattr(m, "measured", False):  # off the fixtures
        busy = busy & (m.measured_mask.reshape(1, -1) > 0)
    i = int(busy.sum(-1).argmax())
    return obs.voxels[i : i + 1].clone(), mem[i : i + 1].clone(), obs.proprio[i : i + 1].clone()


def perceive_world(
    model: Any,
    history: CellHistory | None,
    near_memory: NearPointMemory | None,
    obs: Any,
    memory: torch.Tensor,
) -> Any:
    """:func:`~toolaware_core.perception.motion.perceive` of a world observation with the occupancy
    ``memory``: its voxels, proprio and target velocity, and its near points through ``near_memory``."""
    return perceive(
        model,
        history,
        obs.voxels,
        memory,
        obs.proprio,
        target_velocity=obs.target_velocity,
        near_points=near_input(near_memory, obs),
    )


def near_input(memory: NearPointMemory | None, obs: Any) -> torch.Tensor:
    """The near points a model reads for a world observation: the memory moved on to this frame's, or
    the frame's own (no memory)."""
    if memory is None:
        return obs.near_points  # type: ignore[no-any-return]
    return memory.update(obs.near_points, obs.voxels >= 0, obs.proprio)


def _radius_name(r: float) -> str:
    """0.055 -> '5.5cm', 0.1 -> '10cm' (the metric keys' suffix)."""
    return f"{round(r * 100, 1):g}cm"


def _cpu_copy(model: PerceptionModel) -> PerceptionModel:
    import copy

    m = copy.deepcopy(model).cpu().eval()
    return m


@torch.no_grad()
def evaluate_model(
    model: PerceptionModel,
    workcell: Workcell,
    num_envs: int = 32,
    steps: int = 300,
    seed: int = 100_003,
    device: str = "cpu",
    world_factory: Any = None,
    measure_speed: bool = True,
    show_progress: bool = False,
) -> EvalResult:
    """Run ``num_envs`` x ``steps`` held-out ticks and compute the metrics (see module docstring);
    ``show_progress``: a tqdm bar of the ticks on stderr."""
    import sys

    from tqdm import tqdm

    from toolaware_core.perception.train import default_world_factory, world_factory_for

    make_world = world_factory_for(model, world_factory or default_world_factory)
    model = model.to(device).eval()
    world = make_world(workcell, num_envs, device, seed)
    sd = model.self_distance
    if sd is None:
        sd = SelfDistance.from_workcell(workcell).to(device)
    near = occupancy_radius(workcell.workspace.resolution)  # the label's radius
    obs = world.reset()
    lab = world.labels
    n = obs.q.shape[0]
    mem = torch.zeros_like(obs.voxels)
    hist = CellHistory.for_model(model, n, obs.voxels.device)
    nmem = NearPointMemory.for_model(model, n, obs.voxels.device)
    seen = torch.zeros_like(obs.voxels, dtype=torch.bool)
    last_seen = torch.zeros_like(seen)  # each cell's label from the last frame that saw it
    k = torch.zeros(n, 2, device=obs.voxels.device)
    cnt = {
        key: torch.zeros((), dtype=torch.float64, device=device)
        for key in ("vi", "vu", "oi", "ou", "li", "lu", "rt", "rtfp")
    }
    near_tp, near_y, near_pred = (
        torch.zeros(len(NEAR_ARM_RADII_M), dtype=torch.float64, device=device) for _ in range(3)
    )
    occ_hist = torch.zeros(OCC_BINS, dtype=torch.float64, device=device)
    occ_pos = torch.zeros(OCC_BINS, dtype=torch.float64, device=device)
    occ_psum = torch.zeros(OCC_BINS, dtype=torch.float64, device=device)
    T = int(steps)
    vb = np.zeros((T, n))
    vt = np.zeros((T, n))
    kc = np.zeros((T, n, 2))
    sc = np.zeros((T, n, 2))
    dn = np.zeros((T, n), bool)
    md = np.zeros((T, n))
    episodes = n
    hold = memory_holds(model)
    ticks = tqdm(range(T), desc="eval perception", file=sys.stderr, disable=not show_progress, leave=False)
    for t in ticks:
        res = perceive_world(model, hist, nmem, obs, mem)
        prob = res.occupancy()
        pred = prob > 0.5
        y = lab.occupancy.bool()
        vis = lab.visible.bool()
        cnt["vi"] += (pred & y & vis).sum()
        cnt["vu"] += ((pred | y) & vis).sum()
        occl_seen = seen & ~vis
        cnt["oi"] += (pred & y & occl_seen).sum()
        cnt["ou"] += ((pred | y) & occl_seen).sum()
        cnt["li"] += (last_seen & y & occl_seen).sum()
        cnt["lu"] += ((last_seen | y) & occl_seen).sum()
        last_seen = torch.where(vis, y, last_seen)
        d_self = sd(obs.proprio)
        rt = (obs.voxels > 0.5) & (d_self < near) & ~y
        for i, r in enumerate(NEAR_ARM_RADII_M):
            close = d_self < r
            near_tp[i] += (pred & y & close).sum()
            near_y[i] += (y & close).sum()
            near_pred[i] += (pred & close).sum()
        cnt["rt"] += rt.sum()
        cnt["rtfp"] += (rt & pred).sum()
        b = (prob[vis] * OCC_BINS).long().clamp(0, OCC_BINS - 1)
        occ_hist += torch.bincount(b, minlength=OCC_BINS).double()
        occ_pos += torch.bincount(b, weights=y[vis].double(), minlength=OCC_BINS)
        occ_psum += torch.bincount(b, weights=prob[vis].double(), minlength=OCC_BINS)
        seen |= vis
        vb[t], vt[t] = res.v_body.cpu().numpy(), res.v_tool.cpu().numpy()
        kc[t], md[t] = k.cpu().numpy(), obs.mode.float().cpu().numpy()
        step = world.step(world.nominal_action())
        cost = step.costs[:, :2].float()
        sc[t], dn[t] = cost.cpu().numpy(), step.dones.cpu().numpy()
        d = step.dones
        k = torch.where(d[:, None], 0.0, cost)
        mem = torch.where(d.view(n, 1, 1, 1), 0.0, next_memory(hold, prob, obs.voxels, mem))
        seen = seen & ~d.view(n, 1, 1, 1)
        last_seen = last_seen & ~d.view(n, 1, 1, 1)
        if hist is not None:
            hist.reset(d)
        if nmem is not None:
            nmem.reset(d)
        obs, lab = step.obs, step.labels
        episodes += int(d.sum())
    lb, valid_b = violation_within(kc[..., 0], sc[..., 0], dn, HORIZON_TICKS)
    lt, valid_t = violation_within(kc[..., 1], sc[..., 1], dn, HORIZON_TICKS)
    valid_t = valid_t & (np.abs(md - MODE_PROTECTIVE) < 0.5)

    def ratio(a: str, b: str) -> float:
        den = float(cnt[b])
        return float(cnt[a]) / den if den > 0 else float("nan")

    metrics: dict[str, float] = {
        "iou_visible": ratio("vi", "vu"),
        "iou_occluded_seen": ratio("oi", "ou"),
        "iou_occluded_seen_last_seen": ratio("li", "lu"),
        "robot_tool_false_positive_rate": ratio("rtfp", "rt"),
        "critic_auroc_body": auroc(vb[valid_b], lb[valid_b]),
        "critic_auroc_tool": auroc(vt[valid_t], lt[valid_t]),
        "critic_positive_rate_body": float(lb[valid_b].mean()) if valid_b.any() else float("nan"),
        "critic_positive_rate_tool": float(lt[valid_t].mean()) if valid_t.any() else float("nan"),
        "robot_tool_cells": float(cnt["rt"]),
        "episodes": float(episodes),
        "ticks": float(T * n),
    }
    for i, r in enumerate(NEAR_ARM_RADII_M):
        tp, ny, npred = float(near_tp[i]), float(near_y[i]), float(near_pred[i])
        name = _radius_name(r)
        metrics[f"near_arm_recall_{name}"] = tp / ny if ny > 0 else float("nan")
        metrics[f"near_arm_precision_{name}"] = tp / npred if npred > 0 else float("nan")
    if measure_speed:
        sp = inference_ms_cpu_batch1(model, frozen=True)  # what the controller runs
        metrics["inference_ms_cpu_batch1"] = sp["median"]
        metrics["inference_ms_cpu_batch1_p90"] = sp["p90"]
        metrics["inference_ms_cpu_batch1_eager"] = inference_ms_cpu_batch1(model)["median"]
    h = occ_hist.cpu().numpy()
    with np.errstate(invalid="ignore", divide="ignore"):
        occ_bins = (occ_psum.cpu().numpy() / h, occ_pos.cpu().numpy() / h, h)
    return EvalResult(metrics, vb, vt, lb, lt, valid_b, valid_t, occ_bins)


def calibration_plot(result: EvalResult, path: str | Path, title: str = "") -> Path:
    """Reliability diagrams (PNG): critics vs the 0.5 s violation label, occupancy on visible cells."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    ax = axes[0]
    for name, v, lab, ok in (
        ("V_body", result.v_body, result.label_body, result.valid_body),
        ("V_tool (Protective)", result.v_tool, result.label_tool, result.valid_tool),
    ):
        if ok.any():
            mp, fr, c = calibration_bins(v[ok], lab[ok], 10)
            keep = c > 0
            ax.plot(mp[keep], fr[keep], "o-", label=f"{name} (n={int(ok.sum())})")
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.set_xlabel("critic value V")
    ax.set_ylabel("observed: violation within 0.5 s")
    ax.set_title("safety critics")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=8)
    ax = axes[1]
    if result.occ_bins is not None:
        mp, fr, c = result.occ_bins
        keep = c > 0
        ax.plot(mp[keep], fr[keep], "o-", label="visible cells")
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.set_xlabel("predicted occupancy")
    ax.set_ylabel("observed occupied")
    ax.set_title("occupancy")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
