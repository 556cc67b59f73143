"""Camera extrinsics: Kabsch against a known pose with noise, written into the workcell and saved."""

from __future__ import annotations

import numpy as np
import pytest

from toolaware_core.drivers.calibration import (
    CalibrationError,
    apply_calibration,
    calibrate_camera,
    marker_points_world,
    rigid_transform,
)
from toolaware_core.geometry.transforms import make_transform, rotation_angle
from toolaware_core.robot import load_chain
from toolaware_core.workcell import Workcell, load_workcell, save_workcell

MARKER = (0.01, -0.02, 0.08)  # marker in the flange frame [m]


def _observations(wc: Workcell, noise: float, n: int = 15, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    chain = load_chain(wc)
    qs = chain.q_home + rng.uniform(-0.6, 0.6, (n, chain.nq))
    cam = wc.cameras[0]
    T_world_camera = make_transform(cam.pose.xyz, cam.pose.rpy)
    p_world = marker_points_world(wc, qs, MARKER)
    p_camera = (p_world - T_world_camera[:3, 3]) @ T_world_camera[:3, :3]  # R^T (p - t)
    return qs, p_camera + rng.normal(0.0, noise, p_camera.shape)


def test_marker_points_match_fk(workcell: Workcell) -> None:
    chain = load_chain(workcell)
    p = marker_points_world(workcell, chain.q_home[None], MARKER)[0]
    T = chain.T_world_base @ chain.link_pose(chain.q_home, chain.ee_frame)
    np.testing.assert_allclose(p, T[:3, :3] @ MARKER + T[:3, 3])


def test_exact_recovery(workcell: Workcell) -> None:
    qs, pc = _observations(workcell, 0.0)
    r = calibrate_camera(workcell, qs, pc, MARKER)
    cam = workcell.cameras[0]
    np.testing.assert_allclose(r.T_world_camera, make_transform(cam.pose.xyz, cam.pose.rpy), atol=1e-9)
    assert r.rms_m < 1e-9


def test_noisy_recovery_and_residual(workcell: Workcell, tmp_path) -> None:
    # a camera moved from where the file says: calibration finds the true pose
    qs, pc = _observations(workcell, 0.002)
    r = calibrate_camera(workcell, qs, pc, MARKER)
    cam = workcell.cameras[0]
    T_true = make_transform(cam.pose.xyz, cam.pose.rpy)
    assert np.linalg.norm(r.T_world_camera[:3, 3] - T_true[:3, 3]) < 0.005
    assert np.degrees(rotation_angle(r.T_world_camera[:3, :3], T_true[:3, :3])) < 0.5
    assert 0.001 < r.rms_m < 0.005 and r.max_m >= r.rms_m  # about the noise (2 mm per axis)
    s = r.summary()
    assert s["camera"] == cam.name and s["points"] == 15
    wc2 = apply_calibration(workcell, r)
    path = save_workcell(wc2, tmp_path / "cell.yaml")
    back = load_workcell(path).cameras[0]
    T_back = make_transform(back.pose.xyz, back.pose.rpy)
    np.testing.assert_allclose(T_back, r.T_world_camera, atol=1e-9)
    assert wc2.cameras[1:] == workcell.cameras[1:] and wc2.robot == workcell.robot


def test_kabsch_handles_reflection_case() -> None:
    rng = np.random.default_rng(1)
    p = rng.normal(size=(6, 3))
    T = make_transform((0.1, 0.2, 0.3), (3.0, -1.2, 2.5))
    q = p @ T[:3, :3].T + T[:3, 3]
    T_est = rigid_transform(p, q)
    np.testing.assert_allclose(T_est, T, atol=1e-9)
    assert np.linalg.det(T_est[:3, :3]) == pytest.approx(1.0)


def test_bad_inputs(workcell: Workcell) -> None:
    with pytest.raises(CalibrationError, match="at least 3"):
        rigid_transform(np.zeros((2, 3)), np.zeros((2, 3)))
    line = np.outer(np.arange(5.0), [1.0, 0.0, 0.0])
    with pytest.raises(CalibrationError, match="collinear"):
        rigid_transform(line, line)
    with pytest.raises(CalibrationError, match="finite"):
        rigid_transform(np.full((3, 3), np.nan), np.zeros((3, 3)))
    qs, pc = _observations(workcell, 0.0, n=4)
    with pytest.raises(CalibrationError, match="allowed"):
        calibrate_camera(workcell, qs, pc, MARKER, camera="nope")
    with pytest.raises(CalibrationError, match=r"\(K, 6\)"):
        marker_points_world(workcell, np.zeros((3, 5)), MARKER)


def test_calibrate_camera_command(workcell: Workcell, tmp_path, capsys) -> None:
    import json

    from app.cli import main

    qs, pc = _observations(workcell, 0.001)
    np.savez(tmp_path / "obs.npz", q=qs, p_camera=pc)
    out = tmp_path / "cell.yaml"
    argv = ["workcell", "calibrate-camera", "--observations", str(tmp_path / "obs.npz"),
            "--marker", *map(str, MARKER), "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["rms_m"] < 0.003 and rep["written"] == str(out)
    np.testing.assert_allclose(load_workcell(out).cameras[0].pose.xyz, rep["xyz"])
    assert main([*argv[:3], str(tmp_path / "none.npz")]) != 0
