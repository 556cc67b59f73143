"""``toolaware jobs selftest``: a bounded job that exercises the job manager.

It prints one ``PROGRESS`` line per step (see :mod:`toolaware_core.jobs.progress`), writes a small
JSON artifact into its job directory, and can fail on request, so crash, kill, cancel and queue
behaviour can be tested without training anything.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

COMMAND = ("jobs", "selftest")
HELP = "a bounded test job: prints progress lines, writes an artifact, can fail on request"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=20, help="number of steps (1 to 100000)")
    p.add_argument("--step-seconds", type=float, default=0.05, help="sleep per step [s] (0 to 60)")
    p.add_argument("--fail-at", type=int, default=-1, help="exit with an error at this step (-1: never)")
    p.add_argument("--exit-code", type=int, default=3, help="exit status when failing on request")
    p.add_argument("--workcell", default=None, help="optional workcell YAML file (loaded and validated)")


def run(args: argparse.Namespace) -> int:
    from toolaware_core.jobs.errors import JobParamError
    from toolaware_core.jobs.progress import emit_artifact, emit_progress, job_dir

    if not 1 <= args.steps <= 100_000:
        raise JobParamError("--steps", args.steps, "an integer in [1, 100000]")
    if not 0.0 <= args.step_seconds <= 60.0:
        raise JobParamError("--step-seconds", args.step_seconds, "a number in [0, 60]")
    if not 1 <= args.exit_code <= 255:
        raise JobParamError("--exit-code", args.exit_code, "an integer in [1, 255]")
    name = None
    if args.workcell:
        from toolaware_core.workcell import load_workcell

        name = load_workcell(args.workcell).name
        print(f"workcell {name} loaded", flush=True)
    t0 = time.monotonic()
    total = 0.0
    for i in range(1, args.steps + 1):
        if i == args.fail_at:
            print(f"selftest: failing at step {i} on request", file=sys.stderr, flush=True)
            return args.exit_code
        time.sleep(args.step_seconds)
        total += i
        elapsed = time.monotonic() - t0
        eta = elapsed / i * (args.steps - i)
        print(f"step {i}/{args.steps}", flush=True)
        emit_progress(i / args.steps, eta_s=eta, metrics={"step": i, "sum": total}, message="selftest")
    out = job_dir()
    if out is not None:
        result = {"steps": args.steps, "sum": total, "workcell": name}
        (out / "result.json").write_text(json.dumps(result))
        emit_artifact("result.json", kind="report")
    print("selftest: done", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m app.commands.jobs_selftest [options]`` (how the job manager starts it)."""
    from toolaware_core.errors import ToolawareError

    p = argparse.ArgumentParser(prog="python -m app.commands.jobs_selftest", description=HELP)
    add_arguments(p)
    try:
        return run(p.parse_args(argv))
    except ToolawareError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
