"""Kinematics benchmark: batched torch FK speed and accuracy, iterative IK speed and accuracy."""

from __future__ import annotations

import time

import numpy as np
import torch

from toolaware_core.control.ik import solve_ik
from toolaware_core.geometry.transforms import rotation_angle
from toolaware_core.robot import BatchedKinematics, load_robot
from toolaware_core.workcell.schema import Workcell


def bench_kinematics(
    wc: Workcell, *, n_fk: int = 4096, n_ik: int = 300, seed_noise: float = 0.1, seed: int = 0
) -> dict[str, object]:
    """Measure FK throughput (float32, CPU), FK agreement with pinocchio, IK latency and accuracy.

    IK targets are FK of random configurations within 90 % of the joint ranges (so they are
    reachable); seeds are the true configuration perturbed uniformly by up to ``seed_noise`` rad.
    """
    torch.set_num_threads(1)
    robot = load_robot(wc)
    rng = np.random.default_rng(seed)
    lo, hi = robot.q_lower * 0.9, robot.q_upper * 0.9
    # FK throughput, float32 as training uses it.
    bk = BatchedKinematics(robot, dtype=torch.float32)
    q = torch.as_tensor(rng.uniform(lo, hi, (n_fk, robot.nq)), dtype=torch.float32)
    bk.frame_transforms(q)  # warm-up
    reps = 20
    t0 = time.perf_counter()
    for _ in range(reps):
        bk.frame_transforms(q)
    fk_rate = reps * n_fk / (time.perf_counter() - t0)
    # Agreement with pinocchio, in float64 (the precision the runtime uses) and float32.
    q64 = rng.uniform(lo, hi, (256, robot.nq))
    frames = [robot.ee_frame, *sorted({c.link for c in robot.capsules})]
    bk64 = BatchedKinematics(robot, frames=frames, dtype=torch.float64)
    bk32 = BatchedKinematics(robot, frames=frames, dtype=torch.float32)
    T64 = bk64.frame_transforms(torch.as_tensor(q64)).numpy()
    T32 = bk32.frame_transforms(torch.as_tensor(q64, dtype=torch.float32)).double().numpy()
    diff64 = diff32 = 0.0
    for i in range(len(q64)):
        for k, name in enumerate(frames):
            ref = robot.fk(q64[i], name)
            diff64 = max(diff64, float(np.abs(T64[i, k, :3, 3] - ref[:3, 3]).max()))
            diff32 = max(diff32, float(np.abs(T32[i, k, :3, 3] - ref[:3, 3]).max()))
    # IK refinement.
    times, pos_errs, rot_errs, fails = [], [], [], 0
    for _ in range(n_ik):
        q_true = rng.uniform(lo, hi)
        T = robot.fk(q_true)
        q_seed = q_true + rng.uniform(-seed_noise, seed_noise, robot.nq)
        t = time.perf_counter()
        res = solve_ik(robot, T, q_seed)
        times.append(time.perf_counter() - t)
        T_got = robot.fk(res.q)
        pos_errs.append(float(np.linalg.norm(T_got[:3, 3] - T[:3, 3])))
        rot_errs.append(np.degrees(rotation_angle(T_got[:3, :3], T[:3, :3])))
        fails += int(not res.success)
    ms = np.array(times) * 1e3
    return {
        "workcell": wc.name,
        "device": "cpu",
        "torch_threads": torch.get_num_threads(),
        "fk_batch": n_fk,
        "fk_batch_configs_per_s": round(fk_rate),
        "fk_max_abs_diff_vs_pinocchio_m": diff64,
        "fk_max_abs_diff_vs_pinocchio_m_float32": diff32,
        "ik_targets": n_ik,
        "ik_seed_noise_rad": seed_noise,
        "ik_median_ms": float(np.median(ms)),
        "ik_p99_ms": float(np.percentile(ms, 99)),
        "ik_max_pos_err_m": max(pos_errs),
        "ik_max_rot_err_deg": max(rot_errs),
        "ik_failures": fails,
    }
