"""``toolaware bench perception``: the perception model's batch-1 CPU latency, bundles interleaved.

The latency is :func:`~toolaware_core.perception.evaluate.inference_ms_cpu_batch1` (one thread, the
frozen graph the controller runs), the number ``eval perception`` stores as ``inference_ms_cpu_batch1``,
without the rest of the evaluation. Several bundles are timed in turns, round after round, so that on a
shared machine a slow minute costs each of them alike; the load average before and after says how
quiet the machine was. ``torch_kinematics`` also times each bundle with the self distance's kinematics
in the graph's torch ops instead of the warp launch (an entry ``<path> (torch kinematics)``);
``jit_runtime`` also times each bundle's graph in the TorchScript interpreter instead of torch's Static
Runtime (an entry ``<path> (jit runtime)``). ``held_out_scene`` also times each bundle on a tick of a busy
held-out scene (:func:`~toolaware_core.perception.evaluate.held_out_input`, its own closed loop) instead
of the metric's random input (an entry ``<path> (held-out scene)``): the cost of a model that measures
only occupied cells (the path look-ahead) depends on the scene.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from toolaware_core.workcell import Workcell


def bench_perception(
    workcell: Workcell,
    bundles: list[Path],
    repeats: int = 1000,
    rounds: int = 3,
    warmup: int = 50,
    torch_kinematics: bool = False,
    jit_runtime: bool = False,
    held_out_scene: bool = False,
) -> dict[str, Any]:
    """Median and p90 [ms] per round of each bundle's frozen batch-1 perception, timed in turns.

    Returns ``{"bundles": {name: {"graph", "kinematics", "runtime", "median_ms": [...], "p90_ms": [...],
    "best_median_ms"}}, "repeats", "rounds", "loadavg_1min": [before, after]}``.
    """
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.perception.evaluate import held_out_input, inference_ms_cpu_batch1
    from toolaware_core.perception.model import FrozenPerception

    if repeats < 1 or rounds < 1 or warmup < 0:
        raise ValueError(
            f"repeats, rounds, warmup: got {repeats}, {rounds}, {warmup}; allowed: >= 1, >= 1, >= 0"
        )
    # model, warp kinematics, static runtime, inputs (None: the metric's)
    runs: dict[str, tuple[Any, bool | None, bool | None, Any]] = {}
    for p in bundles:
        m = ModelBundle.load(p, workcell).perception
        runs[str(p)] = (m, None, None, None)
        if torch_kinematics:
            runs[f"{p} (torch kinematics)"] = (m, False, None, None)
        if jit_runtime:
            runs[f"{p} (jit runtime)"] = (m, None, False, None)
        if held_out_scene:
            runs[f"{p} (held-out scene)"] = (m, None, None, held_out_input(m, workcell))
    out: dict[str, Any] = {}
    for name, (m, warp, static, _) in runs.items():
        f = FrozenPerception(m, warp_kinematics=warp, static_runtime=static)
        out[name] = {
            "graph": f.graph,
            "kinematics": f.kinematics,
            "runtime": f.runtime,
            "median_ms": [],
            "p90_ms": [],
        }
    load0 = os.getloadavg()[0]
    for _ in range(rounds):
        for name, (m, warp, static, inputs) in runs.items():
            r = inference_ms_cpu_batch1(
                m,
                repeats=repeats,
                warmup=warmup,
                frozen=True,
                warp_kinematics=warp,
                static_runtime=static,
                inputs=inputs,
            )
            out[name]["median_ms"].append(r["median"])
            out[name]["p90_ms"].append(r["p90"])
    for v in out.values():
        v["best_median_ms"] = min(v["median_ms"])
    return {"bundles": out, "repeats": repeats, "rounds": rounds, "loadavg_1min": [load0, os.getloadavg()[0]]}
