"""``toolaware bench api``: command latency, stream rate, concurrent sessions, SQLite after kill -9."""

from __future__ import annotations

import argparse
import json

COMMAND = ("bench", "api")
HELP = (
    "service benchmark: PUT-target-to-stream latency, stream rate, concurrent 50 Hz sessions, kill -9 safety"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument(
        "--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file of the sessions"
    )
    p.add_argument("--commands", type=int, default=200, help="target commands for the latency measurement")
    p.add_argument(
        "--stream-seconds", type=float, default=5.0, help="window of the stream-rate measurement [s]"
    )
    p.add_argument(
        "--window-seconds", type=float, default=4.0, help="window of each concurrent-session step [s]"
    )
    p.add_argument("--max-sessions", type=int, default=16, help="largest number of concurrent sessions tried")
    p.add_argument(
        "--backend", choices=("auto", "mujoco", "kinematic"), default="auto", help="session backend"
    )
    p.add_argument("--no-kill9", action="store_true", help="skip the kill -9 / SQLite check")
    p.add_argument("--json", action="store_true", help="print one JSON object (the default output)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from app.service.bench import ApiBenchConfig, bench_api
    from toolaware_core.jobs.errors import JobParamError

    if not 1 <= args.commands <= 100_000:
        raise JobParamError("--commands", args.commands, "an integer in [1, 100000]")
    if not 1 <= args.max_sessions <= 256:
        raise JobParamError("--max-sessions", args.max_sessions, "an integer in [1, 256]")
    if not 0.5 <= args.stream_seconds <= 600 or not 0.5 <= args.window_seconds <= 600:
        raise JobParamError(
            "--stream-seconds/--window-seconds", (args.stream_seconds, args.window_seconds), "[0.5, 600]"
        )
    cfg = ApiBenchConfig(
        commands=args.commands,
        stream_s=args.stream_seconds,
        sessions_window_s=args.window_seconds,
        max_sessions=args.max_sessions,
        backend=args.backend,
        kill9=not args.no_kill9,
    )
    print(json.dumps(bench_api(cfg, Path(args.workcell)), indent=2))
    return 0
