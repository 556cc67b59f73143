"""Checks that span several fields of a workcell (each class checks its own fields itself)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from toolaware_core.errors import WorkcellError
from toolaware_core.geometry.transforms import invert_transform, make_transform
from toolaware_core.workcell.schema import CameraConfig, Workcell

BUILTIN_ROBOTS = ("indy7", "ur5e")
"""Names of the robot descriptions shipped with Toolaware."""


def resolve_urdf_path(wc: Workcell) -> Path | None:
    """Absolute path of the workcell's URDF, or None for a built-in robot."""
    if wc.robot.model in BUILTIN_ROBOTS:
        return None
    p = Path(wc.robot.model)
    if not p.is_absolute() and wc.source_dir:
        p = Path(wc.source_dir) / p
    return p


def workspace_corners(wc: Workcell) -> np.ndarray:
    """The 8 corners of the workspace box in the world frame, (8, 3) [m]."""
    T = make_transform(wc.workspace.pose.xyz, wc.workspace.pose.rpy)
    half = np.asarray(wc.workspace.size) / 2
    local = np.array(list(itertools.product(*[(-h, h) for h in half])))
    return local @ T[:3, :3].T + T[:3, 3]


def visible_fraction(cam: CameraConfig, points_world: np.ndarray) -> float:
    """Share of the points inside the camera's frustum and depth range."""
    T_cam_world = invert_transform(make_transform(cam.pose.xyz, cam.pose.rpy))
    p = points_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    fx, fy, cx, cy = cam.focal_lengths()
    w, h = cam.resolution
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = fx * p[:, 0] / z + cx
        v = fy * p[:, 1] / z + cy
    ok = (z > cam.range_m[0]) & (z < cam.range_m[1]) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return float(ok.mean())


def check_workcell(wc: Workcell) -> None:
    """Cross-field checks: robot source, cameras that see the workspace.

    Raises:
        WorkcellError: naming the field, the value and what is allowed.
    """
    model = wc.robot.model
    if model not in BUILTIN_ROBOTS:
        if not model.endswith(".urdf"):
            raise WorkcellError(
                "robot.model", model, f"a built-in robot {list(BUILTIN_ROBOTS)} or a path to a .urdf file"
            )
        path = resolve_urdf_path(wc)
        assert path is not None
        if not path.is_file():
            raise WorkcellError("robot.model", model, f"an existing URDF file (looked for {path})")
    # A camera must see a good part of the workspace: sample its volume on a coarse lattice.
    centre = np.asarray(wc.workspace.pose.xyz)
    samples = np.concatenate([workspace_corners(wc), centre[None]], axis=0)
    lattice = (samples[:8] + centre) / 2  # points half way between centre and corners
    samples = np.concatenate([samples, lattice], axis=0)
    for i, cam in enumerate(wc.cameras):
        frac = visible_fraction(cam, samples)
        if frac < 0.3:
            raise WorkcellError(
                f"cameras[{i}].pose",
                {"xyz": cam.pose.xyz, "rpy": cam.pose.rpy},
                f"a pose from which the camera sees the workspace (it sees {frac:.0%} of sample "
                "points of the workspace box; at least 30% needed: point it at the workspace "
                f"centre {tuple(round(float(c), 3) for c in centre)} within {cam.range_m} m)",
            )
