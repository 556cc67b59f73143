"""``toolaware studio``: the web app to configure a workcell, train for it and run it live."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from app.service.real_session import RealSessionOptions

COMMAND = ("studio",)
HELP = "open the Toolaware Studio (viser web app) on loopback and print its URL"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from app.studio.client import RENDER_QUALITIES
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file to open")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default: loopback only)")
    p.add_argument("--port", type=int, default=8080, help="TCP port (0: pick a free one)")
    p.add_argument(
        "--max-seconds", type=float, default=None, help="stop after this many seconds (tests, demos)"
    )
    p.add_argument("--geometry-hz", type=float, default=15.0, help="point cloud / occupancy update rate [Hz]")
    p.add_argument(
        "--scene-hz",
        type=float,
        default=15.0,
        help="scene update rate (robot, target, obstacles; each redraws the browser's 3D view) [Hz]",
    )
    p.add_argument(
        "--pixel-ratio",
        type=float,
        default=None,
        help="fixed canvas pixel ratio of the 3D view, in the printed URL (default: viser's adaptive one); "
        "0.5 keeps a browser without a GPU responsive",
    )
    p.add_argument(
        "--render-quality",
        choices=RENDER_QUALITIES,
        default="auto",
        help="how the browser draws the 3D view: auto (default) draws cheaper - no antialiasing, pixel "
        "ratio 0.5 unless --pixel-ratio - when the browser's WebGL runs on a software renderer "
        "(no GPU); software: always; full: viser's defaults",
    )
    p.add_argument("--no-live", action="store_true", help="without the Live panel")
    p.add_argument("--no-train", action="store_true", help="without the Train panel")
    p.add_argument(
        "--api-port",
        type=int,
        default=8081,
        help="port of the headless REST/WebSocket API served in the same process (0: a free one)",
    )
    p.add_argument("--no-api", action="store_true", help="without the headless API")
    real = p.add_argument_group(
        "real robot", "the Live panel drives a REAL arm instead of the MuJoCo simulation (docs/studio.md)"
    )
    real.add_argument(
        "--robot",
        choices=["indy"],
        default=None,
        help="opt in to a real robot: the Indy7 over IndyDCP3 (default: the simulation)",
    )
    real.add_argument("--robot-ip", default=None, help="controller address: HOST or HOST:PORT (with --robot)")
    real.add_argument("--robot-index", type=int, default=0, help="IndyDCP3 robot index (0: ports 2000x)")
    real.add_argument("--rpc-timeout-ms", type=float, default=100.0, help="deadline of every robot call [ms]")
    real.add_argument(
        "--camera",
        default="realsense",
        help="realsense | realsense:SERIAL | recorded:PATH.npz (with --robot)",
    )
    real.add_argument("--camera-name", default=None, help="workcell camera to use (default: the first)")
    real.add_argument("--controller", default="ours", help="registered controller: ours | ik")
    real.add_argument(
        "--dry-run",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="compute and show commands, send nothing (default); --no-dry-run streams to the arm",
    )
    real.add_argument(
        "--speed-scale", type=float, default=0.5, help="multiplies the speed limits, in (0, 1] (default 0.5)"
    )
    real.add_argument(
        "--heartbeat-timeout",
        type=float,
        default=1.0,
        help="dead-man: hold when no browser has been connected for this long [s]",
    )


def real_options(args: argparse.Namespace) -> RealSessionOptions | None:
    """The ``RealSessionOptions`` of ``--robot ...`` (None without ``--robot``); exits on bad use."""
    if args.robot is None:
        if args.robot_ip is not None:
            raise SystemExit("toolaware studio: --robot-ip needs --robot indy (the real-robot opt-in)")
        return None
    if not args.robot_ip:
        raise SystemExit("toolaware studio: --robot indy needs --robot-ip HOST[:PORT]")
    from pathlib import Path

    from app.service.real_session import RealSessionOptions

    kind, _, arg = args.camera.partition(":")
    if kind not in ("realsense", "recorded") or (kind == "recorded" and not arg):
        raise SystemExit(
            f"toolaware studio: --camera: got {args.camera!r}; allowed: realsense, realsense:SERIAL, recorded:PATH"
        )
    if not 0 < args.speed_scale <= 1:
        raise SystemExit(f"toolaware studio: --speed-scale: got {args.speed_scale}; allowed: (0, 1]")
    return RealSessionOptions(
        robot_ip=args.robot_ip,
        robot=args.robot,
        robot_index=args.robot_index,
        rpc_timeout_s=args.rpc_timeout_ms / 1e3,
        camera=args.camera,
        recorded_path=Path(arg) if kind == "recorded" else None,
        camera_name=args.camera_name,
        controller=args.controller,
        dry_run=args.dry_run,
        speed_scale=args.speed_scale,
        heartbeat_timeout_s=args.heartbeat_timeout,
    )


def run(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from app.studio.client import describe_render_quality
    from app.studio.server import Studio, StudioConfig
    from app.studio.util import free_port

    real = real_options(args)
    port = args.port if args.port else free_port(args.host)
    studio = Studio(
        StudioConfig(
            workcell=Path(args.workcell),
            host=args.host,
            port=port,
            geometry_hz=args.geometry_hz,
            scene_hz=args.scene_hz,
            pixel_ratio=args.pixel_ratio,
            render_quality=args.render_quality,
            real=real,
            live=not args.no_live,
            train=not args.no_train,
            api_port=None if args.no_api else args.api_port,
            api_token=os.environ.get("TOOLAWARE_TOKEN"),
        )
    )
    print(f"Toolaware Studio: {studio.url}", flush=True)
    print(
        f"Render quality:   {describe_render_quality(args.render_quality, studio.client_root is not None)}",
        flush=True,
    )
    if real is not None:
        mode = "DRY RUN (nothing is sent)" if args.dry_run else "STREAMING (the arm moves)"
        print(f"Live panel drives a REAL robot: {args.robot} at {args.robot_ip}, {mode}", flush=True)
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
