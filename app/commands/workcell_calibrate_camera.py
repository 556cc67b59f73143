"""``toolaware workcell calibrate-camera``: camera extrinsics from flange-marker observations."""

from __future__ import annotations

import argparse
import json

COMMAND = ("workcell", "calibrate-camera")
HELP = (
    "estimate a camera pose from a flange marker seen at known joint configurations; write it into a workcell"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument(
        "--observations",
        required=True,
        help="npz with q (K, nq) joint configurations [rad] and p_camera (K, 3) marker in the camera frame [m]",
    )
    p.add_argument(
        "--marker", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
        help="marker position in the flange frame [m]",
    )  # fmt: skip
    p.add_argument("--camera", default=None, help="workcell camera name (default: the first)")
    p.add_argument("--out", default=None, help="write the calibrated workcell here (YAML)")
    p.add_argument("--overwrite", action="store_true", help="allow --out to replace an existing file")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from toolaware_core.drivers.calibration import CalibrationError, apply_calibration, calibrate_camera
    from toolaware_core.workcell import load_workcell, save_workcell

    wc = load_workcell(args.workcell)
    path = Path(args.observations)
    if not path.is_file():
        raise CalibrationError(f"--observations: {path} does not exist; allowed: an npz with q and p_camera")
    with np.load(path) as z:
        missing = {"q", "p_camera"} - set(z.keys())
        if missing:
            raise CalibrationError(f"--observations {path}: missing {sorted(missing)}; allowed: q, p_camera")
        qs, pc = z["q"], z["p_camera"]
    res = calibrate_camera(wc, qs, pc, args.marker, camera=args.camera)
    out = res.summary()
    if args.out:
        out["written"] = str(save_workcell(apply_calibration(wc, res), args.out, overwrite=args.overwrite))
    print(json.dumps(out, indent=2))
    return 0
