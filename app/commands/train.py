"""``toolaware train``: perception, then policy, then evaluation, for one workcell (``runs/<id>/``)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys

COMMAND = ("train",)
HELP = "train everything for a workcell: perception -> policy -> evaluation -> runs/<id>/ (bundle + report)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.jobs.train_options import add_pipeline_arguments

    add_pipeline_arguments(p)
    p.add_argument("--json", action="store_true", help="print the whole report as JSON at the end")


def run(args: argparse.Namespace) -> int:
    from toolaware_core.jobs.train_pipeline import run_from_args

    report = run_from_args(args, "toolaware " + shlex.join(sys.argv[1:]))
    if args.json:
        from toolaware_core.jobs.train_pipeline import plain_json

        print(json.dumps(plain_json(report), indent=2, allow_nan=False))
    else:
        print(f"bundle: {report['bundle']}")
        ev = report["evaluation"]
        for mode in ("protective", "engage"):
            m = ev[mode]
            print(f"{mode:11s} success {m['success']:.1f} %  collision {m['collision']:.2f} %  "
                  f"tool violation {m['tool_violation']:.2f} %")  # fmt: skip
    return 0
