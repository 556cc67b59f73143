"""Throughput of the batched world (``toolaware bench world``): env-steps per second with and without camera."""

from __future__ import annotations

import resource
import time
from dataclasses import replace
from typing import Any

import torch

from toolaware_core.workcell.schema import Workcell
from toolaware_core.world.config import WorldConfig
from toolaware_core.world.world import BatchedWorld


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _run(world: BatchedWorld, steps: int) -> dict[str, Any]:
    """Step with the nominal controller's actions; time ``world.step`` only (wall and process CPU)."""
    dev = world.device
    wall = cpu = 0.0
    ctrl = 0.0
    costs = torch.zeros(4, device=dev)
    dones = 0
    for _ in range(steps):
        _sync(dev)
        t0 = time.perf_counter()
        q_des = world.nominal_action()
        _sync(dev)
        t1, c1 = time.perf_counter(), time.process_time()
        out = world.step(q_des)
        _sync(dev)
        wall += time.perf_counter() - t1
        cpu += time.process_time() - c1
        ctrl += t1 - t0
        costs += out.costs.sum(0)
        dones += int(out.dones.sum())
    n = world.num_envs * steps
    return {
        "steps_per_s": n / wall,
        "steps_per_s_process_cpu": n / max(cpu, 1e-9),
        "step_ms": 1e3 * wall / steps,
        "nominal_action_ms": 1e3 * ctrl / steps,
        "cost_rates": (costs / n).tolist(),
        "episodes_ended": dones,
    }


def bench_world(
    wc: Workcell,
    device: str = "cpu",
    envs: int = 128,
    steps: int = 40,
    warmup: int = 4,
    seed: int = 0,
    config: WorldConfig | None = None,
) -> dict[str, Any]:
    """Measure the world on ``device`` with ``envs`` environments.

    ``steps_per_s_camera``: env-steps per second of ``world.step`` at the default camera rate (a frame
    every ``camera_every`` ticks), labels on. ``steps_per_s_no_camera``: the same world with frames
    only at episode starts. Actions come from the nominal controller (timed apart). Wall-clock time;
    on a shared CPU the process CPU time is reported too.
    """
    dev = torch.device(device)
    cfg = config or WorldConfig()
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    t0 = time.perf_counter()
    world = BatchedWorld(wc, envs, device=dev, seed=seed, config=cfg)
    _sync(dev)
    build_s = time.perf_counter() - t0
    _run(world, warmup)
    cam = _run(world, steps)
    del world
    world = BatchedWorld(wc, envs, device=dev, seed=seed, config=replace(cfg, camera_every=10**9))
    _run(world, warmup)
    nocam = _run(world, steps)
    rays_frame = world.rays_per_frame
    if dev.type == "cuda":
        peak = torch.cuda.max_memory_allocated(dev) / 2**20
        name = torch.cuda.get_device_name(dev)
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        name = "cpu"
    return {
        "device": str(dev),
        "device_name": name,
        "envs": envs,
        "steps": steps,
        "torch_threads": torch.get_num_threads(),
        "steps_per_s_camera": round(cam["steps_per_s"], 1),
        "steps_per_s_no_camera": round(nocam["steps_per_s"], 1),
        "steps_per_s_camera_process_cpu": round(cam["steps_per_s_process_cpu"], 1),
        "steps_per_s_no_camera_process_cpu": round(nocam["steps_per_s_process_cpu"], 1),
        "step_ms_camera": round(cam["step_ms"], 3),
        "step_ms_no_camera": round(nocam["step_ms"], 3),
        "nominal_action_ms": round(cam["nominal_action_ms"], 3),
        "rays_per_frame": rays_frame,
        "rays_per_step": rays_frame / cfg.camera_every,
        "camera_every": cfg.camera_every,
        "camera_hz": wc.control.rate_hz / cfg.camera_every,
        "primitives": {
            "robot_capsules": len(world.chain.capsules),
            "tool_parts": int(world.tool.part_centre.shape[1] + world.tool.cable_p0.shape[1]),
            "obstacles_max": world.K,
            "fixtures": int(world.fixtures.shape[0]),
        },
        "cost_rates_nominal": [round(v, 4) for v in cam["cost_rates"]],
        "build_s": round(build_s, 2),
        "peak_mem_mb": round(peak, 1),
        "peak_mem_kind": "cuda max_memory_allocated" if dev.type == "cuda" else "process max RSS",
    }


def device_agreement(wc: Workcell, device: str = "cuda", envs: int = 64, seed: int = 0) -> dict[str, float]:
    """Run the same state on the CPU and on ``device``; report the largest differences.

    The scene is drawn on the CPU and copied to the device world (the random streams of the two
    devices differ), then both take one tick with the same joint targets; the noise-free camera
    depths of the new state are compared ray by ray.
    """
    cfg = WorldConfig(target_pool=256, terminate_on_collision=False)
    a = BatchedWorld(wc, envs, device="cpu", seed=seed, config=cfg)
    b = BatchedWorld(wc, envs, device=device, seed=seed, config=cfg)
    names = ["q", "dq", "q_hist", "q_des_prev", "q_des_prev2", "T_base_target", "mode", "steps", "p_ee_prev"]
    names += ["obst", "obst_cyl", "obst_on", "obst_vel"]
    for n in names:
        setattr(b, n, getattr(a, n).to(b.device))
    for n in a.tool.__dataclass_fields__:
        setattr(b.tool, n, getattr(a.tool, n).to(b.device))
    q_des = a.nominal_action()
    qd_dev = b.nominal_action().cpu()
    oa, ob = a.step(q_des), b.step(q_des.to(b.device))
    idx_a, idx_b = torch.arange(envs), torch.arange(envs, device=b.device)
    ta = a.cameras[0].cast(a._primitives(idx_a))
    tb = b.cameras[0].cast(b._primitives(idx_b)).cpu()
    hit_a, hit_b = torch.isfinite(ta), torch.isfinite(tb)
    both = hit_a & hit_b
    return {
        "nominal_action_max_abs_diff": float((qd_dev - q_des).abs().max()),
        "q_max_abs_diff": float((ob.obs.q.cpu() - oa.obs.q).abs().max()),
        "reward_max_abs_diff": float((ob.reward.cpu() - oa.reward).abs().max()),
        "costs_equal_fraction": float((ob.costs.cpu() == oa.costs).float().mean()),
        "esdf_max_abs_diff": float((ob.labels.esdf.cpu() - oa.labels.esdf).abs().max()),
        "min_clearance_max_abs_diff": float(
            (ob.info["min_clearance"].cpu() - oa.info["min_clearance"]).abs().max()
        ),
        "depth_hit_agreement": float((hit_a == hit_b).float().mean()),
        "depth_max_abs_diff": float((ta[both] - tb[both]).abs().max()) if bool(both.any()) else 0.0,
        "depth_frac_within_1mm": float(((ta[both] - tb[both]).abs() < 1e-3).float().mean()),
    }
