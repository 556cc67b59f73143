"""``toolaware serve``: the headless REST + WebSocket service (docs/service.md)."""

from __future__ import annotations

import argparse

COMMAND = ("serve",)
HELP = "run the headless service (REST under /api/v1, OpenAPI at /docs, WebSocket session streams)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from app.service.config import ServiceConfig

    d = ServiceConfig()
    p.add_argument(
        "--host", default=d.host, help="address to bind (non-loopback needs --token or $TOOLAWARE_TOKEN)"
    )
    p.add_argument("--port", type=int, default=d.port, help="TCP port")
    p.add_argument("--token", default=None, help="bearer token for mutating endpoints and streams")
    p.add_argument("--runs", default=str(d.runs_root), help="runs root: job records, logs, artifacts")
    p.add_argument("--workcells", default=str(d.workcells_root), help="workcells root (YAML files)")
    p.add_argument("--max-jobs", type=int, default=d.max_concurrent_jobs, help="jobs running at once (K)")
    p.add_argument("--max-sessions", type=int, default=d.max_sessions, help="live sessions at once")
    p.add_argument(
        "--max-queued", type=int, default=d.max_queued_jobs, help="jobs waiting at once (more: 429)"
    )
    p.add_argument("--protect-reads", action="store_true", help="require the token for GET requests too")
    p.add_argument(
        "--session-backend", choices=("auto", "mujoco", "kinematic"), default="auto", help="live loop backend"
    )
    p.add_argument(
        "--allow-real-robot",
        action="store_true",
        help="accept real-robot sessions (driver 'real', dry run by default); needs --token even on loopback",
    )
    p.add_argument("--max-seconds", type=float, default=None, help="stop after this long (for tests)")


def run(args: argparse.Namespace) -> int:
    import threading
    from pathlib import Path

    from app.service.config import ServiceConfig, token_from_env
    from app.service.server import make_server
    from app.service.sessions import KinematicBackend, MujocoBackend, SessionBackend

    cfg = ServiceConfig(
        host=args.host,
        port=args.port,
        token=token_from_env(args.token),
        runs_root=Path(args.runs),
        workcells_root=Path(args.workcells),
        max_concurrent_jobs=args.max_jobs,
        max_sessions=args.max_sessions,
        max_queued_jobs=args.max_queued,
        protect_reads=args.protect_reads,
        allow_real_robot=args.allow_real_robot,
    )
    backend: SessionBackend | None = {
        "auto": None,
        "mujoco": MujocoBackend(),
        "kinematic": KinematicBackend(),
    }[args.session_backend]
    server = make_server(cfg, backend, log_level="info")
    if args.max_seconds is not None:
        t = threading.Timer(args.max_seconds, lambda: setattr(server, "should_exit", True))
        t.daemon = True
        t.start()
    print(
        f"toolaware service on http://{args.host}:{args.port}  (docs: /docs, auth: {cfg.token is not None},"
        f" real robot: {cfg.allow_real_robot})",
        flush=True,
    )
    server.run()
    return 0
