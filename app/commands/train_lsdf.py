"""``toolaware train lsdf``: train the learned-SDF perception of the baselines."""

from __future__ import annotations

import argparse
import json
import sys

COMMAND = ("train", "lsdf")
HELP = "train the pose-conditioned learned SDF (baseline perception) on generated scenes"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument("--out", default=None, help="weights file (default models/lsdf_<workcell>.pt)")
    p.add_argument("--scenes", type=int, default=2000, help="training scenes")
    p.add_argument("--steps", type=int, default=3000, help="optimizer steps")
    p.add_argument("--batch", type=int, default=32, help="scenes per step")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="training device")
    p.add_argument("--seed", type=int, default=0, help="seed")
    p.add_argument("--smoke", action="store_true", help="tiny budget (CI)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON (the default output)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from toolaware_core.baselines.lsdf_train import TrainConfig, train_lsdf
    from toolaware_core.errors import ToolawareError
    from toolaware_core.workcell import load_workcell
    from toolaware_core.workcell.summary import REPO_ROOT

    for name in ("scenes", "steps", "batch"):
        if getattr(args, name) < 1:
            raise ToolawareError(f"--{name}: got {getattr(args, name)}; allowed: an integer >= 1")
    wc_path = Path(args.workcell)
    out = Path(args.out) if args.out else REPO_ROOT / "models" / f"lsdf_{wc_path.stem}.pt"
    cfg = TrainConfig(
        scenes=args.scenes, steps=args.steps, batch=args.batch, device=args.device, seed=args.seed
    )
    if args.smoke:
        cfg = TrainConfig(scenes=16, val_scenes=4, steps=20, batch=8, device=args.device, seed=args.seed)

    def progress(step: int, m: dict[str, float]) -> None:
        print(f"PROGRESS step {step} loss {m['loss']:.4f}", file=sys.stderr, flush=True)

    metrics = train_lsdf(
        load_workcell(wc_path), out, cfg, command="toolaware " + " ".join(sys.argv[1:]), progress=progress
    )
    print(json.dumps({"out": str(out), **metrics}, indent=2))
    return 0
