"""``toolaware studio``: the web app to configure a workcell, train for it and run it live."""

from __future__ import annotations

import argparse

COMMAND = ("studio",)
HELP = "open the Toolaware Studio (viser web app) on loopback and print its URL"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file to open")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default: loopback only)")
    p.add_argument("--port", type=int, default=8080, help="TCP port (0: pick a free one)")
    p.add_argument(
        "--max-seconds", type=float, default=None, help="stop after this many seconds (tests, demos)"
    )
    p.add_argument("--geometry-hz", type=float, default=15.0, help="point cloud / occupancy update rate [Hz]")
    p.add_argument("--no-live", action="store_true", help="without the Live panel")
    p.add_argument("--no-train", action="store_true", help="without the Train panel")
    p.add_argument(
        "--api-port",
        type=int,
        default=8081,
        help="port of the headless REST/WebSocket API served in the same process (0: a free one)",
    )
    p.add_argument("--no-api", action="store_true", help="without the headless API")


def run(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from app.studio.server import Studio, StudioConfig
    from app.studio.util import free_port

    port = args.port if args.port else free_port(args.host)
    studio = Studio(
        StudioConfig(
            workcell=Path(args.workcell),
            host=args.host,
            port=port,
            geometry_hz=args.geometry_hz,
            live=not args.no_live,
            train=not args.no_train,
            api_port=None if args.no_api else args.api_port,
            api_token=os.environ.get("TOOLAWARE_TOKEN"),
        )
    )
    print(f"Toolaware Studio: {studio.url}", flush=True)
    if studio.api is not None:
        print(
            f"Toolaware API:    {studio.api.url}/api/v1 (OpenAPI docs at {studio.api.url}/docs)", flush=True
        )
    try:
        studio.wait(args.max_seconds)
    except KeyboardInterrupt:
        pass
    finally:
        studio.close()
    return 0
