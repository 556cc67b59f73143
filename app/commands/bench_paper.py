"""``toolaware bench paper``: Table I, Table II, tracking grid and compute, side by side with the paper.

Also runnable as ``python -m app.commands.bench_paper ...`` (same options), which imports nothing of
the other commands (the GPU machine has no uvicorn / FastAPI for ``toolaware serve``'s parser).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

COMMAND = ("bench", "paper")
HELP = "the paper's experiments (Table I/II, tracking grid, compute): JSON, markdown report and plots"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.eval.table1 import METHODS
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument("--out", default="runs/bench_paper", help="output folder (JSON, report.md, PNGs, trials/)")
    p.add_argument(
        "--trials", type=int, default=50, help="Table I trials per condition and method (paper: 50)"
    )
    p.add_argument(
        "--methods", default=",".join(METHODS), help=f"comma-separated Table I rows of {list(METHODS)}"
    )
    p.add_argument("--conditions", default="static,0.2,0.4", help="comma-separated of static, 0.2, 0.4")
    p.add_argument("--mppi-samples", type=int, default=4000, help="MPPI samples per tick (paper: 4000)")
    p.add_argument("--bundle", default=None, help="bundle of ours (default models/<workcell>.pt)")
    p.add_argument("--lsdf", default=None, help="learned-SDF weights (default models/lsdf_<workcell>.pt)")
    p.add_argument("--camera-decimation", type=int, default=2, help="render every k-th camera pixel")
    p.add_argument("--no-grid", action="store_true", help="skip the tracking-error grid")
    p.add_argument("--grid-points", type=int, default=None, help="at most this many grid targets")
    p.add_argument("--grid-mppi-samples", type=int, default=None, help="MPPI samples in the grid")
    p.add_argument("--table2-episodes", type=int, default=0, help="Table II episodes per mode (0 skips)")
    p.add_argument(
        "--table2-teacher",
        action="store_true",
        help="add the privileged teacher (ground truth) to Table II as a reference row",
    )
    p.add_argument("--no-compute", action="store_true", help="skip the latency / memory measurements")
    p.add_argument("--compute-ticks", type=int, default=30, help="ticks per method for latency / memory")
    p.add_argument("--seed", type=int, default=0, help="first scenario seed")
    p.add_argument(
        "--workers", type=int, default=None,
        help="worker processes for the Table I and grid trials (default: CPU cores - 1; 1 = serial)",
    )  # fmt: skip
    p.add_argument(
        "--device", choices=("auto", "cpu", "cuda"), default="auto",
        help="MPPI's device (auto: cuda when available); the other methods run on the CPU",
    )  # fmt: skip
    p.add_argument(
        "--gpu-workers",
        type=int,
        default=4,
        help="with cuda: MPPI trials in flight at most while CPU trials remain",
    )
    p.add_argument(
        "--compact", action="store_true",
        help="write only paper_bench.json, report.md and 3 PNGs in --out (no trials/*.npz)",
    )  # fmt: skip
    p.add_argument(
        "--replot", metavar="DIR", default=None,
        help="only redraw report.md and the PNGs of DIR from its paper_bench.json (nothing is run)",
    )  # fmt: skip
    p.add_argument(
        "--table1-budget", type=float, default=None, metavar="S",
        help="start no Table I trial after S seconds (trials run seed-major: every row keeps the first seeds)",
    )  # fmt: skip
    p.add_argument("--verbose", action="store_true", help="one line per finished trial on stderr")
    p.add_argument("--quiet", action="store_true", help="no progress bars on stderr")
    p.add_argument("--json", action="store_true", help="print the result JSON on stdout")


def run(args: argparse.Namespace) -> int:

    from toolaware_core.errors import ToolawareError

    if args.replot:
        return _replot(Path(args.replot), compact=args.compact)
    from toolaware_core.eval.paper_bench import PaperBenchConfig, run_paper_bench
    from toolaware_core.eval.parallel import default_workers
    from toolaware_core.eval.table1 import CONDITIONS, METHODS
    from toolaware_core.workcell import load_workcell

    methods = tuple(m for m in args.methods.split(",") if m)
    conds = tuple(c for c in args.conditions.split(",") if c)
    for m in methods:
        if m not in METHODS:
            raise ToolawareError(f"--methods: got {m!r}; allowed: {list(METHODS)}")
    for c in conds:
        if c not in CONDITIONS:
            raise ToolawareError(f"--conditions: got {c!r}; allowed: {list(CONDITIONS)}")
    if args.trials < 1:
        raise ToolawareError(f"--trials: got {args.trials}; allowed: an integer >= 1")
    if args.mppi_samples < 2:
        raise ToolawareError(f"--mppi-samples: got {args.mppi_samples}; allowed: an integer >= 2")
    workers = default_workers() if args.workers is None else args.workers
    if workers < 1:
        raise ToolawareError(f"--workers: got {workers}; allowed: an integer >= 1")
    if args.gpu_workers < 1:
        raise ToolawareError(f"--gpu-workers: got {args.gpu_workers}; allowed: an integer >= 1")
    cfg = PaperBenchConfig(
        trials=args.trials,
        methods=methods,
        conditions=conds,
        mppi_samples=args.mppi_samples,
        bundle=args.bundle,
        lsdf=args.lsdf,
        camera_decimation=args.camera_decimation,
        grid=not args.no_grid,
        grid_points=args.grid_points,
        grid_mppi_samples=args.grid_mppi_samples,
        table2_episodes=args.table2_episodes,
        table2_teacher=args.table2_teacher,
        compute=not args.no_compute,
        compute_ticks=args.compute_ticks,
        seed0=args.seed,
        workers=workers,
        gpu_workers=args.gpu_workers,
        device=args.device,
        compact=args.compact,
        quiet=args.quiet,
        table1_budget_s=args.table1_budget,
    )
    wc_path = Path(args.workcell)
    progress = (lambda s: print(s, file=sys.stderr, flush=True)) if args.verbose else None
    res = run_paper_bench(
        load_workcell(wc_path),
        wc_path,
        Path(args.out),
        cfg,
        command="toolaware bench paper " + " ".join(_argv()),
        progress=progress,
    )
    if args.json:
        print(json.dumps(res, indent=2, default=str))
    else:
        print(f"wrote {Path(args.out) / 'paper_bench.json'} and {Path(args.out) / 'report.md'}")
    return 0


def _argv() -> list[str]:
    """The options after ``bench paper`` (whichever entry point ran)."""
    a = sys.argv[1:]
    return a[2:] if a[:2] == ["bench", "paper"] else a


def _replot(folder: Path, compact: bool) -> int:
    from toolaware_core.errors import ToolawareError
    from toolaware_core.eval.report import write_report

    path = folder / "paper_bench.json"
    if not path.is_file():
        raise ToolawareError(f"--replot: {str(path)!r} not found; allowed: a folder written by bench paper")
    res = json.loads(path.read_text())
    md = write_report(res, folder, compact=compact or not (folder / "trials").is_dir())
    print(f"wrote {md}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m app.commands.bench_paper``: this command alone."""
    from toolaware_core.errors import ToolawareError

    p = argparse.ArgumentParser(prog="toolaware bench paper", description=HELP)
    add_arguments(p)
    try:
        return run(p.parse_args(argv))
    except ToolawareError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
