"""Table I of the paper: success and collision rates in the dynamic test, every method, in MuJoCo.

Protocol (paper, Evaluation in Dynamic Settings): the flange target sweeps across the workspace at
0.25 m/s; the obstacle stands at the middle of the path (static) or is spawned at the side and moves
toward the middle at 0.2 / 0.4 m/s (scenarios ``dynamic_static``, ``dynamic_0.2``, ``dynamic_0.4`` of
:mod:`toolaware_core.sim.scenarios`). Each method runs the same seeds ``seed0 .. seed0 + trials - 1``
per condition, lock-step (the simulation waits for the controller), at the workcell's control rate.

A trial is a success when the scenario's goal is reached without collision, a collision when the
robot body (or the tool in Protective mode) touches an obstacle; rates are in percent of trials.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toolaware_core.workcell.schema import Workcell

CONDITIONS: dict[str, str] = {"static": "dynamic_static", "0.2": "dynamic_0.2", "0.4": "dynamic_0.4"}
"""Table I column -> scenario name."""

METHODS: tuple[str, ...] = (
    "gt+apf", "gt+mppi", "hull+apf", "hull+mppi", "lsdf+apf", "lsdf+mppi", "ours", "ours+guard",
    "ours+guard-near",
)  # fmt: skip
"""Table I rows, as JSON keys ``<perception>+<controller>``; ``ours+guard`` is ours with the guarded
switch (``ControllerConfig.switch_guard_cost``, docs/policy.md, session 12), ``ours+guard-near`` the same
guard also seeing the cloud's obstacle returns next to the robot (``switch_guard_near_points``, session
13); neither is in the paper."""

PAPER_TABLE1: dict[str, tuple[float, float, float, float]] = {
    "gt+apf": (100, 0, 2, 18),
    "gt+mppi": (100, 0, 6, 56),
    "hull+apf": (54, 16, 78, 82),
    "hull+mppi": (72, 0, 50, 72),
    "lsdf+apf": (96, 4, 8, 38),
    "lsdf+mppi": (100, 0, 16, 65),
    "ours": (100, 0, 6, 36),
}
"""The paper's Table I: (static success, static collision, collision 0.2, collision 0.4) [%]."""


def controller_name(method: str) -> str:
    """Registry name of a Table I key (``gt+apf`` -> ``gt-apf``; ``ours`` stays)."""
    return method.replace("+", "-")


@dataclass(frozen=True)
class Table1Config:
    """How Table I is run."""

    trials: int = 50
    """Trials per condition and method (paper: 50)."""
    seed0: int = 0
    """First scenario seed."""
    methods: tuple[str, ...] = METHODS
    """Rows to run."""
    conditions: tuple[str, ...] = ("static", "0.2", "0.4")
    """Columns to run (keys of CONDITIONS)."""
    camera_decimation: int = 2
    """Render every k-th camera pixel (1 = the full 640 x 480; 2 = 320 x 240 rays)."""
    controller_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Registry options per method key (e.g. ``{"gt+mppi": {"mppi": MppiConfig(...)}}``)."""
    record_dir: str | None = None
    """Write the first trial of every (method, condition) as ``<dir>/<method>_<condition>.npz``."""
    path_every: int = 0
    """Keep every k-th tick of the first trial's flange path and critics in its row (0: none)."""


@dataclass(frozen=True)
class TrialRow:
    """One trial, flattened for the JSON."""

    method: str
    condition: str
    seed: int
    outcome: str
    steps: int
    time_s: float
    min_clearance: float
    final_pos_err: float
    total_ms_p50: float
    wall_s: float
    trace: dict[str, list[Any]] | None = None
    """Subsampled flange path and critics of the first trial (``path_every`` > 0), for the plots."""


def summarize(rows: list[TrialRow]) -> dict[str, Any]:
    """Rates [%] per method from trial rows: static_success, static_collision, collision_0.2, collision_0.4."""
    out: dict[str, Any] = {}
    for m in sorted({r.method for r in rows}, key=lambda k: METHODS.index(k) if k in METHODS else 99):
        mine = [r for r in rows if r.method == m]
        entry: dict[str, Any] = {}
        counts = {}
        for cond in ("static", "0.2", "0.4"):
            rs = [r for r in mine if r.condition == cond]
            counts[cond] = len(rs)
            if not rs:
                continue
            coll = 100.0 * sum(r.outcome == "collision" for r in rs) / len(rs)
            succ = 100.0 * sum(r.outcome == "success" for r in rs) / len(rs)
            if cond == "static":
                entry["static_success"] = succ
                entry["static_collision"] = coll
            else:
                entry[f"collision_{cond}"] = coll
                entry[f"success_{cond}"] = succ
        ran = [n for n in counts.values() if n > 0]
        entry["trials"] = min(ran) if ran else 0
        entry["trials_per_condition"] = counts
        lat = [r.total_ms_p50 for r in mine if np.isfinite(r.total_ms_p50)]
        entry["latency_ms_p50"] = float(np.median(lat)) if lat else float("nan")
        out[m] = entry
    return out


@dataclass(frozen=True)
class Table1Trial:
    """One Table I trial, the unit of work of the parallel runner (picklable)."""

    method: str
    """Table I key (``gt+apf``, ..., ``ours``)."""
    condition: str
    """Column (``static``, ``0.2``, ``0.4``)."""
    seed: int
    """Scenario seed."""
    options: dict[str, Any] = field(default_factory=dict)
    """Registry options of the controller."""
    camera_decimation: int = 2
    """Camera pixel decimation."""
    record_path: str | None = None
    """Write the trajectory here (npz), or None."""
    path_every: int = 0
    """Keep every k-th flange position and critic value in the row (0: none)."""
    gpu: bool = False
    """The controller runs on CUDA (MPPI with ``device="cuda"``)."""

    def label(self) -> str:
        """``<method> <condition> seed <k>``."""
        return f"{self.method} {self.condition} seed {self.seed}"

    def run(self, workcell: Workcell) -> TrialRow:
        """Run the lock-step trial."""
        from toolaware_core.sim.loop import run_trial

        t0 = time.perf_counter()
        rec = self.record_path
        tmp = None
        if rec is None and self.path_every > 0:
            import tempfile

            tmp = tempfile.NamedTemporaryFile(suffix=".npz", delete=False)
            tmp.close()
            rec = tmp.name
        try:
            res = run_trial(
                workcell,
                CONDITIONS[self.condition],
                controller_name(self.method),
                self.seed,
                controller_options=self.options,
                camera_decimation=self.camera_decimation,
                record_path=rec,
            )
            trace = _trace(Path(rec), self.path_every) if rec is not None and self.path_every > 0 else None
        finally:
            if tmp is not None:
                Path(tmp.name).unlink(missing_ok=True)
        return TrialRow(
            self.method,
            self.condition,
            self.seed,
            res.outcome,
            res.steps,
            res.time_s,
            float(res.min_clearance),
            float(res.final_pos_err),
            float(res.timing_p50_ms.get("total_ms", float("nan"))),
            time.perf_counter() - t0,
            trace,
        )


def _trace(path: Path, every: int) -> dict[str, list[Any]]:
    """Every ``every``-th row of a recording: t, flange xyz (world), V_body, V_tool, first collision tick."""
    d = np.load(path)
    sl = slice(None, None, every)
    hit = np.nonzero(d["collision"])[0]
    return {
        "t": np.round(d["t"][sl], 3).tolist(),
        "p_world_ee": np.round(d["p_world_ee"][sl], 4).tolist(),
        "v_body": np.round(np.nan_to_num(d["v_body"][sl], nan=-1.0), 3).tolist(),
        "v_tool": np.round(np.nan_to_num(d["v_tool"][sl], nan=-1.0), 3).tolist(),
        "collision_tick": int(hit[0]) if hit.size else None,
        "p_collision": np.round(d["p_world_ee"][hit[0]], 4).tolist() if hit.size else None,
    }


def table1_units(cfg: Table1Config) -> list[Table1Trial]:
    """Every (method, condition, seed) of the configuration, in table order."""
    units = []
    for method in cfg.methods:
        opts = cfg.controller_options.get(method, {})
        gpu = str(opts.get("device", "cpu")).startswith("cuda")
        for cond in cfg.conditions:
            for k in range(cfg.trials):
                rec = None
                if cfg.record_dir is not None and k == 0:
                    rec = str(Path(cfg.record_dir) / f"{method.replace('+', '_')}_{cond}.npz")
                every = cfg.path_every if k == 0 else 0
                units.append(
                    Table1Trial(method, cond, cfg.seed0 + k, opts, cfg.camera_decimation, rec, every, gpu)
                )
    return units


def run_table1(
    workcell: Workcell,
    cfg: Table1Config | None = None,
    progress: Callable[[str], None] | None = None,
    *,
    workers: int = 1,
    gpu_workers: int = 1,
    quiet: bool = True,
    deadline: float | None = None,
) -> tuple[dict[str, Any], list[TrialRow]]:
    """Run every (method, condition, seed) trial; returns (the ``table1`` dict, the trial rows).

    ``workers`` > 1 runs the trials in that many processes (same rows as the serial run);
    ``progress`` gets one line per finished trial, ``quiet=False`` shows a tqdm bar on stderr;
    no trial starts after ``deadline`` (``time.monotonic()``): the rows then hold the trials that ran
    (seed-major, so every method and condition has the first seeds).
    """
    from toolaware_core.eval.parallel import run_units

    cfg = cfg or Table1Config()
    if cfg.record_dir is not None:
        Path(cfg.record_dir).mkdir(parents=True, exist_ok=True)

    def done(u: Table1Trial, row: TrialRow) -> str:
        msg = f"{u.label()}: {row.outcome} ({row.wall_s:.1f} s)"
        if progress is not None:
            progress(msg)
        return msg

    units = table1_units(cfg)
    rank = {m: k for k, m in enumerate(cfg.methods)}
    rows = run_units(
        workcell, units, workers, gpu_workers, desc="Table I", quiet=quiet, on_result=done,
        dispatch_key=lambda u: (u.seed, rank[u.method], u.condition),  # seed-major: even counts if stopped
        deadline=deadline,
    )  # fmt: skip
    done_rows = [r for r in rows if r is not None]
    return summarize(done_rows), done_rows


def rows_as_dicts(rows: list[TrialRow]) -> list[dict[str, Any]]:
    """Trial rows as JSON-ready dicts."""
    return [asdict(r) for r in rows]
