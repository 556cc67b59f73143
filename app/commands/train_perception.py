"""``toolaware train perception``: joint training of the occupancy encoder-decoder and safety critics."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from toolaware_core.perception.config import PerceptionConfig
    from toolaware_core.workcell import Workcell

COMMAND = ("train", "perception")
HELP = "train the perception model and body/tool safety critics for a workcell (writes a model bundle)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument(
        "--smoke", action="store_true", help="tiny configuration that finishes in minutes on a CPU"
    )
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"), help="torch device")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt if it exists")
    p.add_argument(
        "--out", default=None, help="output folder (default: $TOOLAWARE_JOB_DIR or runs/perception/<stem>)"
    )
    p.add_argument("--budget-minutes", type=float, default=None, help="wall-clock budget of this run [min]")
    p.add_argument("--num-envs", type=int, default=None, help="parallel environments")
    p.add_argument("--seed", type=int, default=None, help="training seed")
    p.add_argument("--bundle-out", default=None, help="also copy the bundle to this path (e.g. models/X.pt)")
    p.add_argument("--no-eval", action="store_true", help="skip the held-out evaluation at the end")
    p.add_argument(
        "--init-from",
        default=None,
        help="start from this bundle's perception weights (same workcell; new critic inputs start at zero)",
    )
    p.add_argument(
        "--critic-only",
        action="store_true",
        help="train only the critic head (the latent stays; with --init-from, that bundle's policy is kept)",
    )
    p.add_argument(
        "--heads-only",
        action="store_true",
        help="train the occupancy decoder and the critic head, encoder frozen (the latent stays; with "
        "--init-from, that bundle's policy is kept)",
    )
    p.add_argument(
        "--critic-motion",
        action="store_true",
        help="give the critic the obstacle-motion features (docs/perception.md, session 16; new inputs start "
        "at zero with --init-from)",
    )
    p.add_argument(
        "--critic-path",
        action="store_true",
        help="give the critic the path look-ahead: the nominal IK's next 0.5 s and its clearance to the "
        "predicted cells (docs/perception.md, session 21; new inputs start at zero with --init-from)",
    )
    p.add_argument(
        "--path-target-motion",
        action="store_true",
        help="with --critic-path: the look-ahead steers toward the target moved along its velocity (a "
        "sweeping waypoint; docs/perception.md, session 25); the model then reads the target velocity",
    )
    p.add_argument(
        "--critic-near-points",
        action="store_true",
        help="give the critic the near points' clearance (the cloud's obstacle returns inside the arm's shell, "
        "at the current and, with --critic-path, the path poses; docs/perception.md, session 25; the "
        "training world then keeps them)",
    )
    p.add_argument(
        "--near-points-memory",
        action="store_true",
        help="with --critic-near-points: the near points of earlier frames stay while the arm hides them "
        "(docs/perception.md, session 25)",
    )
    p.add_argument(
        "--visibility-input",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the occupancy head reads which cells the cameras saw this frame (default off; docs/perception.md, "
        "session 17; its new input starts at zero with --init-from a bundle without it)",
    )
    p.add_argument(
        "--memory-hold",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the memory input keeps each cell's prediction from the last frame that saw it (default off; "
        "docs/perception.md, session 17)",
    )
    p.add_argument("--gamma", type=float, default=None, help="critic discount per 50 Hz tick (default 0.96)")
    p.add_argument("--minibatch", type=int, default=None, help="samples per gradient step (default 2048)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (default 1e-3)")
    p.add_argument(
        "--occ-self-weight",
        type=float,
        default=None,
        help="weight of the occupancy loss on cells within half a cell diagonal of body or tool box (default 1)",
    )
    p.add_argument(
        "--occ-occluded-weight",
        type=float,
        default=None,
        help="weight of the occupancy loss on cells seen earlier in the episode but not now (default 1)",
    )
    p.add_argument(
        "--occ-pos-weight-max",
        type=float,
        default=None,
        help="largest class weight of occupied cells, sqrt(#free / #occupied) of the batch (default 10)",
    )
    p.add_argument(
        "--occ-occluded-pos-weight",
        type=float,
        default=None,
        help="class weight of the occupied cells seen earlier in the episode but not now (default: the "
        "batch's weight)",
    )
    p.add_argument(
        "--occ-near-pos-weight",
        type=float,
        default=None,
        help="class weight (at least) of the occupied cells within --occ-near-m of the robot or tool box "
        "(default: the batch's weight)",
    )
    p.add_argument(
        "--occ-near-m",
        type=float,
        default=None,
        help="the band of --occ-near-pos-weight, from the robot's capsules and the tool box [m] (default 0.2)",
    )
    p.add_argument(
        "--no-stagger",
        action="store_true",
        help="every env's first episode runs the full 10 s from a common start (by default they are cut to "
        "random lengths, docs/perception.md, session 20)",
    )
    p.add_argument("--threads", type=int, default=0, help="CPU threads for torch (0: torch's default)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON (the default output)")


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import json
    import os
    import shlex
    import shutil
    import sys
    from pathlib import Path

    from toolaware_core.jobs.progress import JOB_DIR_ENV
    from toolaware_core.perception.config import PerceptionTrainConfig
    from toolaware_core.perception.train import train_perception
    from toolaware_core.workcell import load_workcell

    if args.threads > 0:
        import torch

        torch.set_num_threads(args.threads)
    wc = load_workcell(args.workcell)
    cfg = PerceptionTrainConfig.smoke() if args.smoke else PerceptionTrainConfig()
    over = {
        k: v
        for k, v in (
            ("budget_minutes", args.budget_minutes),
            ("num_envs", args.num_envs),
            ("seed", args.seed),
            ("gamma", args.gamma),
            ("minibatch", args.minibatch),
            ("lr", args.lr),
            ("occ_self_weight", args.occ_self_weight),
            ("occ_occluded_weight", args.occ_occluded_weight),
            ("occ_pos_weight_max", args.occ_pos_weight_max),
            ("occ_occluded_pos_weight", args.occ_occluded_pos_weight),
            ("occ_near_pos_weight", args.occ_near_pos_weight),
            ("occ_near_m", args.occ_near_m),
            ("critic_only", True if args.critic_only else None),
            ("heads_only", True if args.heads_only else None),
            ("stagger_episodes", False if args.no_stagger else None),
        )
        if v is not None
    }
    cfg = dataclasses.replace(cfg, **over)
    out = (
        args.out or os.environ.get(JOB_DIR_ENV) or str(Path("runs") / "perception" / Path(args.workcell).stem)
    )
    command = "toolaware " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    summary = train_perception(
        wc,
        out,
        cfg,
        device=args.device,
        resume=args.resume,
        command=command,
        evaluate_at_end=not args.no_eval,
        init_from=args.init_from,
        model_config=_model_config(args, wc),
        progress=sys.stderr.isatty() or True,
    )
    if args.bundle_out:
        dst = Path(args.bundle_out)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(summary["bundle"], dst)
        summary["bundle_copy"] = str(dst)
    print(json.dumps(summary, indent=2, default=str).replace("NaN", "null"))
    return 0


def _model_config(args: argparse.Namespace, wc: Workcell) -> PerceptionConfig | None:
    """The architecture the flags ask for, on top of ``--init-from``'s (else the defaults); None when no
    flag changes it (the source's, or the defaults; a --resume keeps the checkpoint's)."""
    import dataclasses

    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.perception.config import PerceptionConfig

    over: dict[str, Any] = {"critic_motion": True} if args.critic_motion else {}
    if args.critic_path:
        over["critic_path"] = True
    if args.path_target_motion:
        over["path_target_motion"] = True
    if args.critic_near_points:
        over["critic_near_points"] = True
    if args.near_points_memory:
        over["near_points_memory"] = True
    for name in ("visibility_input", "memory_hold"):
        if getattr(args, name) is not None:
            over[name] = bool(getattr(args, name))
    if not over:
        return None
    base = PerceptionConfig()
    if args.init_from:
        base = ModelBundle.load(args.init_from, wc).perception.config
    return dataclasses.replace(base, **over)
