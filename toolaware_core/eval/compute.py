"""Compute cost of every method: per-tick latency in the closed loop and peak memory.

Each method runs in its own subprocess (so that peak memory is its own): a lock-step MuJoCo trial of
``ticks`` control ticks of ``dynamic_0.2``; the controller's ``total_ms`` is collected every tick
(perception + planning + limits; the camera and the physics are not included). Peak memory is the
subprocess's peak resident set size (:func:`peak_rss_kb`: its own memory's high-water mark ``VmHWM``, not
``ru_maxrss``, which on Linux carries the spawning process's peak across the exec), MuJoCo and the camera
included; the ``ik``
controller (no perception) is run the same way as the reference, and ``rss_over_ik_mb`` is the
difference. MPPI's planning step alone is also timed at the paper's 4,000 samples x 25 steps.
"""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import numpy as np

_CHILD = r"""
import json, sys, time
import numpy as np, torch
torch.set_num_threads(int(sys.argv[4]))
from toolaware_core.workcell import load_workcell
from toolaware_core.control.registry import make_controller
from toolaware_core.sim.loop import SimLoop
from toolaware_core.sim.scenarios import make_scenario
wc = load_workcell(sys.argv[1])
name, ticks = sys.argv[2], int(sys.argv[3])
opts = json.loads(sys.argv[5])
if "mppi_samples" in opts:
    from toolaware_core.control.mppi import MppiConfig
    opts["mppi"] = MppiConfig(num_samples=int(opts.pop("mppi_samples")))
ctrl = make_controller(name, wc, **opts)
loop = SimLoop(wc, ctrl, make_scenario("dynamic_0.2", wc, 0), camera_decimation=int(sys.argv[6]))
ms = []
for _ in range(ticks):
    snap = loop.step()
    ms.append(snap.timings.get("total_ms", float("nan")))
    if loop.done:
        break
from toolaware_core.eval.compute import peak_rss_kb
print(json.dumps({"total_ms": ms, "maxrss_kb": peak_rss_kb()}))
"""


def peak_rss_kb() -> float:
    """This process's peak resident set size [KiB]: ``VmHWM`` of ``/proc/self/status`` (the high-water
    mark of the process's own memory, restarted by an exec), else ``ru_maxrss`` (KiB on Linux). On Linux
    ``ru_maxrss`` keeps the largest of the process's memories across exec, and a child that Python's
    ``subprocess`` spawns starts in its parent's memory (vfork): every child then reports at least the
    parent's peak (session 26: 1,479 MB for every method of ``bench paper``)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1])  # "VmHWM:   123456 kB"
    except OSError:
        pass
    import resource

    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


def _run_child(
    workcell_path: str, name: str, ticks: int, threads: int, opts: dict[str, Any], decimation: int
) -> dict[str, Any]:
    cmd = [
        sys.executable,
        "-c",
        _CHILD,
        workcell_path,
        name,
        str(ticks),
        str(threads),
        json.dumps(opts),
        str(decimation),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if p.returncode != 0:
        return {"error": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"exit {p.returncode}"}
    return json.loads(p.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def _stats(ms: list[float]) -> dict[str, float]:
    a = np.asarray([m for m in ms[1:] if np.isfinite(m)])  # the first tick includes lazy set-up
    if a.size == 0:
        return {
            "latency_ms_p50": float("nan"),
            "latency_ms_p99": float("nan"),
            "latency_ms_mean": float("nan"),
        }
    return {
        "latency_ms_p50": float(np.percentile(a, 50)),
        "latency_ms_p99": float(np.percentile(a, 99)),
        "latency_ms_mean": float(a.mean()),
    }


def mppi_step_latency(
    workcell: Any, samples: int = 4000, ticks: int = 5, device: str = "cpu"
) -> dict[str, Any]:
    """Wall time of one MPPI planning step (GT field, one obstacle) at ``samples`` x 25 steps [ms]."""
    import time

    import torch

    from toolaware_core.baselines.field import GroundTruthField, PerceptionInput
    from toolaware_core.baselines.shapes import Primitive
    from toolaware_core.control.mppi import MppiConfig, MppiController
    from toolaware_core.geometry.transforms import make_transform
    from toolaware_core.robot.chain import load_chain

    chain = load_chain(workcell)
    f = GroundTruthField(workcell)
    box = Primitive("box", make_transform((0.55, 0.0, 0.2), (0, 0, 0)), (0.1, 0.1, 0.4))
    f.update(PerceptionInput(q=chain.q_home, stamp=0.0, obstacles=(box,)))
    m = MppiController(chain, f, workcell.dt, MppiConfig(num_samples=samples), device=device)
    q = chain.q_home.copy()
    T = chain.link_pose(q, chain.ee_frame)
    T[1, 3] += 0.3
    m.step(q, T)
    if device != "cpu":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    out = []
    for _ in range(ticks):
        t0 = time.perf_counter()
        q = m.step(q, T)
        if device != "cpu":
            torch.cuda.synchronize()
        out.append((time.perf_counter() - t0) * 1e3)
    res = {"samples": samples, "horizon_steps": m.T, "step_ms_median": float(np.median(out)), "ticks": ticks,
           "device": device, "torch_threads": torch.get_num_threads()}  # fmt: skip
    if device != "cpu":
        res["gpu"] = torch.cuda.get_device_name()
        res["gpu_peak_mem_mb"] = torch.cuda.max_memory_allocated() / 2**20
    return res


def run_compute(
    workcell_path: str,
    methods: dict[str, tuple[str, dict[str, Any]]],
    ticks: int = 30,
    threads: int = 1,
    camera_decimation: int = 2,
    parallel: int = 1,
) -> dict[str, Any]:
    """Latency and peak memory of each method (name -> (registry name, JSON-able options)).

    ``parallel`` subprocesses run at once (each with ``threads`` torch threads; keep
    ``parallel * threads`` within the idle cores, or the latencies include preemption).
    """
    from concurrent.futures import ThreadPoolExecutor

    jobs: dict[str, tuple[str, dict[str, Any]]] = {"ik": ("ik", {}), **methods}
    with ThreadPoolExecutor(max(1, parallel)) as ex:
        futs = {k: ex.submit(_run_child, workcell_path, n, ticks, threads, o, camera_decimation)
                for k, (n, o) in jobs.items()}  # fmt: skip
        got = {k: f.result() for k, f in futs.items()}
    ref = got.pop("ik")
    ref_mb = ref.get("maxrss_kb", float("nan")) / 1024
    out: dict[str, Any] = {
        "protocol": f"{ticks} lock-step ticks of dynamic_0.2 per method, {threads} torch thread(s), "
        f"subprocess each, {max(1, parallel)} at once",
        "reference_ik": {**_stats(ref.get("total_ms", [])), "peak_rss_mb": ref_mb},
        "methods": {},
    }
    for key, (_, opts) in methods.items():
        r = got[key]
        if "error" in r:
            out["methods"][key] = {"error": r["error"]}
            continue
        rss = r["maxrss_kb"] / 1024
        out["methods"][key] = {
            **_stats(r["total_ms"]),
            "peak_rss_mb": rss,
            "rss_over_ik_mb": rss - ref_mb,
            "options": opts,
        }
    return out
