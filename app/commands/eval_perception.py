"""``toolaware eval perception``: held-out occupancy IoU, robot/tool false positives, critic AUROC, speed."""

from __future__ import annotations

import argparse

COMMAND = ("eval", "perception")
HELP = "evaluate a perception bundle on held-out episodes (prints JSON, writes a calibration PNG)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument("--bundle", default=None, help="model bundle (default: the shipped models/<stem>.pt)")
    p.add_argument(
        "--envs", type=int, default=256, help="parallel held-out environments (256: about 350 episodes)"
    )
    p.add_argument("--steps", type=int, default=300, help="control ticks per environment (50 Hz)")
    p.add_argument("--seed", type=int, default=100_003, help="world seed (training never uses it)")
    p.add_argument(
        "--sweep-fraction",
        type=float,
        default=0.0,
        help="share of held-out episodes whose target sweeps to its final pose at 0.1-0.35 m/s, as a streamed "
        "waypoint does (default 0: the issue's metric set; docs/perception.md, session 25)",
    )
    p.add_argument("--device", default="cpu", choices=("auto", "cpu", "cuda"), help="device of the rollouts")
    p.add_argument("--plot", default=None, help="calibration PNG (default: runs/eval/perception_<stem>.png)")
    p.add_argument(
        "--update-bundle", action="store_true", help="store the metrics (and this command) in the bundle file"
    )
    p.add_argument("--threads", type=int, default=0, help="CPU threads for torch (0: torch's default)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (stderr)")
    p.add_argument("--json", action="store_true", help="print one JSON object (the default output)")


def run(args: argparse.Namespace) -> int:
    import json
    import math
    from pathlib import Path

    from toolaware_core.errors import ToolawareError
    from toolaware_core.perception.bundle import ModelBundle, load_shipped_bundle
    from toolaware_core.perception.evaluate import calibration_plot, evaluate_model
    from toolaware_core.perception.train import resolve_device
    from toolaware_core.workcell import load_workcell

    if args.envs < 1 or args.steps < 1:
        raise ToolawareError(f"--envs / --steps: got {args.envs} / {args.steps}; allowed: integers >= 1")
    if args.threads > 0:
        import torch

        torch.set_num_threads(args.threads)
    if args.sweep_fraction != 0.0 and args.update_bundle:
        raise ToolawareError(
            f"--update-bundle with --sweep-fraction {args.sweep_fraction}: a bundle stores the metrics "
            "of the default held-out set only; allowed: one of the two"
        )
    wc = load_workcell(args.workcell)
    if args.bundle:
        bundle = ModelBundle.load(args.bundle, wc)
        src = args.bundle
    else:
        bundle = load_shipped_bundle(wc, args.workcell)
        from toolaware_core.perception.bundle import shipped_bundle_path

        src = str(shipped_bundle_path(args.workcell))
    factory = None
    if args.sweep_fraction != 0.0:
        from toolaware_core.perception.near_points import NearPointsConfig, reads_near_points
        from toolaware_core.world import BatchedWorld, WorldConfig

        near = NearPointsConfig() if reads_near_points(bundle.perception) else None
        world_cfg = WorldConfig(
            sweep_fraction=args.sweep_fraction, near_points=near
        )  # refuses a bad fraction

        def factory(wc_: object, n: int, device: str, seed: int) -> BatchedWorld:
            return BatchedWorld(wc_, num_envs=n, device=device, seed=seed, config=world_cfg)  # type: ignore[arg-type]

    dev = resolve_device(args.device)
    res = evaluate_model(
        bundle.perception,
        wc,
        num_envs=args.envs,
        steps=args.steps,
        seed=args.seed,
        device=dev,
        world_factory=factory,
        show_progress=not args.quiet,
    )
    stem = Path(args.workcell).stem
    plot = Path(args.plot) if args.plot else Path("runs") / "eval" / f"perception_{stem}.png"
    calibration_plot(res, plot, title=f"{wc.name}: {Path(src).name}")
    # NaN (e.g. an AUROC without any violation in the episodes) is printed as null: strict JSON
    out: dict[str, object] = {
        k: (None if math.isnan(v) else round(v, 6)) if isinstance(v, float) else v
        for k, v in res.metrics.items()
    }
    out["episodes"] = int(res.metrics["episodes"])
    out["sweep_fraction"] = args.sweep_fraction
    out.update({"bundle": src, "trained": bundle.trained, "calibration_png": str(plot), "device": dev})
    if args.update_bundle:
        import shlex
        import sys

        bundle.metrics = {k: v for k, v in res.metrics.items() if not math.isnan(v)}
        bundle.extra["eval_command"] = "toolaware " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        bundle.save(src)
    print(json.dumps(out, indent=2, allow_nan=False))
    return 0
