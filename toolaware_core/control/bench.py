"""``toolaware bench control``: per-stage latency of the tool-aware controller, memory, tracking error.

Latency: the controller steps along the paper's sweep (the target moves 0.25 m/s across the
workspace, the arm tracks the command perfectly) on a fixed set of 640 x 480 camera frames of the
cell (table, two obstacle boxes, a floor and a wall, so that nearly every pixel returns a point; cast
analytically in numpy with the workcell noise model, so the CPU and the CUDA runs see the same clouds). One CPU thread. Stages: voxelize (cloud -> grid), inference
(perception + critics + policy), IK refinement (ticks on the IK branch only), total (the whole
``compute`` call, checks and limits included). The frames go in as depth images (the organized cloud
a depth camera delivers; voxelized by :class:`DepthVoxelizer`); ``cpu_points_input`` repeats the CPU
run with the same frames as (N, 3) point arrays.

Latency is measured with every tick on the IK branch (``force_ik``: threshold 1), the costlier path.

Free-space tracking error: the ``free`` scenario in MuJoCo (position servos, no obstacles), the flange
distance to each of its three targets at the end of that target's 2 s segment, as configured
(Protective mode) and in Engage mode, with the branch counts (a critic that sees danger in free space
sends the ticks to the RL branch and the error grows); where MuJoCo is not installed the arm is taken
to track the command exactly (``free_space_method``).
"""

from __future__ import annotations

import dataclasses
import resource
import time
from typing import Any

import numpy as np
import torch

from toolaware_core.control.controller import ControllerConfig, ToolAwareController
from toolaware_core.workcell.schema import Workcell


def _stats(v: list[float]) -> dict[str, float] | None:
    if not v:
        return None
    a = np.asarray(v)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "mean": float(a.mean()),
        "n": int(len(a)),
    }


def bench_frames(wc: Workcell, n_frames: int = 4, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(depth (H, W), points (M, 3)) frames of the workcell's first camera at its resolution (noisy)."""
    from toolaware_core.geometry.transforms import make_transform
    from toolaware_core.sim.synthetic import synthetic_frame

    ws = wc.workspace
    c = np.asarray(ws.pose.xyz)
    top = max((f.pose.xyz[2] + f.size[2] / 2 for f in wc.fixtures), default=0.0)
    out = []
    for k in range(n_frames):
        dy = 0.1 * k
        boxes = [
            (make_transform((c[0], c[1] - 0.15 + dy, top + 0.15), (0, 0, 0)), np.array([0.1, 0.1, 0.3])),
            (
                make_transform((c[0] + 0.1, c[1] + 0.3 - dy, top + 0.1), (0, 0, 0.3)),
                np.array([0.15, 0.1, 0.2]),
            ),
        ]
        room = [  # a floor under the table and a wall behind it: every pixel sees something
            (make_transform((c[0], c[1], top - 0.76), (0, 0, 0)), np.array([8.0, 8.0, 0.02])),
            (make_transform((c[0], c[1] + 1.8, top), (0, 0, 0)), np.array([8.0, 0.02, 4.0])),
        ]
        out.append(synthetic_frame(wc, boxes + room, seed=seed + k))
    return out


def bench_latency(
    wc: Workcell,
    device: str = "cpu",
    ticks: int = 300,
    bundle: object | None = None,
    frames: list[tuple[np.ndarray, np.ndarray]] | None = None,
    warmup: int = 20,
    cloud_input: str = "depth",
    force_ik: bool = True,
) -> dict[str, Any]:
    """Per-stage timing percentiles [ms] of ``ticks`` controller steps on ``device``; the frames go in
    as depth images (``cloud_input="depth"``, the organized cloud a depth camera delivers) or as
    (M, 3) point arrays (``"points"``). ``force_ik`` sets the switch threshold to 1 so that every tick
    runs the IK refinement (the costlier branch: the RL branch skips it), whatever the critic says."""
    from toolaware_core.control.controller import _load_runtime_robot

    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    robot = _load_runtime_robot(wc)
    cfg = ControllerConfig(device=device, critic_threshold=1.0 if force_ik else None)
    ctrl = ToolAwareController(wc, bundle, robot=robot, config=cfg)
    frames = frames if frames is not None else bench_frames(wc)
    kin = ctrl.kin
    chain = kin.chain
    q = chain.q_home.copy()
    T0 = kin.fk(q)
    ctrl.reset(q)
    lo, hi = np.asarray(wc.targets.position_min), np.asarray(wc.targets.position_max)
    y0, y1 = lo[1] + 0.1, hi[1] - 0.1
    T_start = T0.copy()
    T_start[:3, 3] = [np.clip(0.55, lo[0], hi[0]), y0, np.clip(0.3, lo[2], hi[2])]
    # start at the first target so the IK branch stays local
    q, ok, _ = kin.ik(T_start, q)
    ctrl.reset(q)
    speed = 0.25
    rec: dict[str, list[float]] = {"voxelize_ms": [], "inference_ms": [], "ik_ms": [], "total_ms": []}
    branches: dict[str, int] = {}
    dt = wc.dt
    for k in range(warmup + ticks):
        s = (k * dt * speed) % (2 * (y1 - y0))
        y = y0 + (s if s <= y1 - y0 else 2 * (y1 - y0) - s)
        T = T_start.copy()
        T[1, 3] = y
        depth, pts = frames[k % len(frames)]
        if cloud_input == "depth":
            cmd = ctrl.step(None, q, np.zeros(chain.nq), T, stamp=k * dt, now=k * dt, depth=depth)
        else:
            cmd = ctrl.step(pts, q, np.zeros(chain.nq), T, stamp=k * dt, now=k * dt)
        if k < warmup:
            continue
        q = cmd.q_des
        tm = cmd.diag.timings
        branches[cmd.diag.branch] = branches.get(cmd.diag.branch, 0) + 1
        for key in ("voxelize_ms", "inference_ms", "total_ms"):
            if key in tm:
                rec[key].append(tm[key])
        if cmd.diag.branch == "ik":
            rec["ik_ms"].append(tm["ik_ms"])
    out: dict[str, Any] = {key: _stats(v) for key, v in rec.items()}
    out["branches"] = branches
    out["points_per_cloud"] = int(np.mean([len(f[1]) for f in frames]))
    out["cloud_input"] = cloud_input
    out["force_ik"] = force_ik
    vox = (
        next(iter(ctrl._depth_vox.values())) if cloud_input == "depth" and ctrl._depth_vox else ctrl.voxelizer
    )
    out["voxelizer"] = f"{type(vox).__name__}[{vox.backend}]"
    out["kinematics"] = type(kin).__name__
    out["ticks"] = ticks
    out["device_name"] = torch.cuda.get_device_name() if device == "cuda" else "cpu"
    if device == "cuda":
        out["gpu_mem_gb"] = torch.cuda.max_memory_allocated() / 1e9
        out["gpu_mem_reserved_gb"] = torch.cuda.max_memory_reserved() / 1e9
    return out


def free_space_tracking_error_mm(
    wc: Workcell, bundle: object | None = None, seed: int = 0, segments: int = 3, mode: str | None = None
) -> tuple[float, str, dict[str, int]]:
    """Largest flange-to-target distance [mm] at the end of each of the first ``segments`` target
    segments (2 s each) of the ``free`` scenario."""
    from toolaware_core.control.controller import _load_runtime_robot
    from toolaware_core.sim.scenarios import make_scenario

    sc = make_scenario("free", wc, seed)
    if mode is not None:
        sched = sc.schedule
        sc.schedule = lambda t, T: dataclasses.replace(sched(t, T), mode=mode)  # type: ignore[arg-type]
    robot = _load_runtime_robot(wc)
    ctrl = ToolAwareController(wc, bundle, robot=robot)
    seg_ticks = int(round(2.0 / wc.dt))
    n = min(int(round(sc.duration_s / wc.dt)), segments * seg_ticks)
    errs: list[float] = []
    try:
        from toolaware_core.sim.loop import SimLoop

        loop = SimLoop(wc, ctrl, sc, camera_decimation=4)
        for k in range(1, n + 1):
            snap = loop.step()
            if k % seg_ticks == 0:
                p_ee = loop.world.T_base_ee()[:3, 3]
                errs.append(float(np.linalg.norm(p_ee - snap.T_base_target[:3, 3])))
        return max(errs) * 1e3, "mujoco", dict(loop.branch_counts)
    except ImportError:
        pass
    from toolaware_core.sim.synthetic import synthetic_frame

    depth = synthetic_frame(wc, [])[0]
    q = sc.q0.copy()
    ctrl.reset(q)
    kin = ctrl.kin
    branches: dict[str, int] = {}
    for k in range(1, n + 1):
        t = (k - 1) * wc.dt
        cmd_sc = sc.command(t, kin.fk(q))
        cmd = ctrl.step(
            None, q, np.zeros_like(q), cmd_sc.T_base_target, mode=cmd_sc.mode, stamp=t, now=t, depth=depth
        )
        q = cmd.q_des
        branches[cmd.diag.branch] = branches.get(cmd.diag.branch, 0) + 1
        if k % seg_ticks == 0:
            errs.append(float(np.linalg.norm(kin.fk(q)[:3, 3] - cmd_sc.T_base_target[:3, 3])))
    return max(errs) * 1e3, "kinematic", branches


def camera_backends_ms(wc: Workcell, reps: int = 3) -> dict[str, float] | None:
    """Median wall time [ms] of one full-resolution frame with each ray caster (None without MuJoCo)."""
    try:
        from toolaware_core.sim.camera import SimDepthCamera
        from toolaware_core.sim.scenarios import make_scenario
        from toolaware_core.sim.world import SimWorld
    except ImportError:
        return None
    sc = make_scenario("dynamic_static", wc, 0)
    try:
        world = SimWorld(wc, sc.obstacles)
    except ImportError:
        return None
    world.reset(sc.q0)
    out = {}
    cams = {"mujoco": world.camera}
    try:
        cams["warp"] = SimDepthCamera(world.model, world.camera.cam, "warp")
        cams["warp"].ray_distances(world.data)  # compile / build the BVH once
    except ImportError:
        pass
    times: dict[str, list[float]] = {k: [] for k in cams}
    for _ in range(reps):  # interleaved, so machine load hits both alike
        for k, cam in cams.items():
            t0 = time.perf_counter()
            cam.ray_distances(world.data)
            times[k].append((time.perf_counter() - t0) * 1e3)
    for k, v in times.items():
        out[f"{k}_raycast_ms"] = float(np.median(v))
    return out


def voxelizer_backends_ms(
    wc: Workcell, frame: tuple[np.ndarray, np.ndarray], reps: int = 5
) -> dict[str, float]:
    """Median wall time [ms] of voxelizing one frame with each CPU backend (points, and depth image)."""
    from toolaware_core.perception.voxelizer import DepthVoxelizer, VoxelGridSpec, Voxelizer

    depth, cloud = frame
    out = {}
    for b in ("torch", "warp"):
        try:
            dv = DepthVoxelizer(VoxelGridSpec.from_workcell(wc), wc.cameras[0], b)  # type: ignore[arg-type]
        except ImportError:
            continue
        dv(depth)
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            dv(depth)
            ts.append((time.perf_counter() - t0) * 1e3)
        out[f"depth_{b}"] = float(np.median(ts))
    for b in ("numpy", "torch", "warp"):
        try:
            v = Voxelizer.for_workcell(wc, b)  # type: ignore[arg-type]
        except ImportError:
            continue
        v(cloud)
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            v(cloud)
            ts.append((time.perf_counter() - t0) * 1e3)
        out[f"points_{b}"] = float(np.median(ts))
    return out


def bench_control(
    wc: Workcell,
    ticks: int = 300,
    bundle: object | None = None,
    cuda: bool | None = None,
    extras: bool = True,
    smoke: bool = False,
) -> dict[str, Any]:
    """Everything ``toolaware bench control --json`` prints (``smoke``: one frame, one free-space segment)."""
    torch.set_num_threads(1)
    frames = bench_frames(wc, 1 if smoke else 4)
    res: dict[str, Any] = {
        "workcell": wc.name,
        "cloud_resolution": list(wc.cameras[0].resolution),
        "bundle": getattr(bundle, "command", None) if bundle is not None else "untrained",
        "torch_threads": torch.get_num_threads(),
    }
    res["cpu"] = bench_latency(wc, "cpu", ticks, bundle, frames)
    if not smoke:
        res["cpu_points_input"] = bench_latency(wc, "cpu", ticks, bundle, frames, cloud_input="points")
    use_cuda = torch.cuda.is_available() if cuda is None else cuda
    res["cuda"] = bench_latency(wc, "cuda", ticks, bundle, frames) if use_cuda else None
    res["gpu_mem_gb"] = res["cuda"]["gpu_mem_gb"] if res["cuda"] else None
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    # as configured (the free scenario runs in Protective mode: the switch decides with max(V_body, V_tool))
    err, method, br = free_space_tracking_error_mm(wc, bundle, segments=1 if smoke else 3)
    res["free_space_tracking_error_mm"] = err
    res["free_space_method"] = method
    res["free_space_branches"] = br
    err_e, _, br_e = free_space_tracking_error_mm(wc, bundle, segments=1 if smoke else 3, mode="engage")
    res["free_space_tracking_error_engage_mm"] = err_e
    res["free_space_branches_engage"] = br_e
    if extras:
        res["voxelizer_backends_ms"] = voxelizer_backends_ms(wc, frames[0])
        res["camera_640x480"] = camera_backends_ms(wc)
    res["goals"] = {
        "cpu.total_ms.p50": 2.0,
        "cpu.total_ms.p99": 5.0,
        "gpu_mem_gb": 0.2,
        "free_space_tracking_error_mm": 0.01,
    }
    return res
