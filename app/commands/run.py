"""``toolaware run``: the real loop on a real arm and camera (or their recorded / fake stand-ins).

``toolaware run --workcell W --robot indy --robot-ip ADDR --camera realsense [--dry-run] [--json]``.
``--camera recorded:PATH`` replays a recorded cloud (``--write-cloud PATH`` writes a synthetic one);
``--robot-ip HOST:PORT`` reaches a fake controller (``python -m toolaware_core.drivers.fake_indy``).
"""

from __future__ import annotations

import argparse
import json

COMMAND = ("run",)
HELP = "run the tool-aware controller on a real arm (Indy7 over IndyDCP3) and camera; --dry-run sends nothing"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument("--robot", default="indy", choices=["indy"], help="robot driver")
    p.add_argument(
        "--robot-ip", default=None, help="controller address: HOST (standard IndyDCP3 ports) or HOST:PORT"
    )
    p.add_argument(
        "--robot-index", type=int, default=0, help="IndyDCP3 robot index (0: ports 2000x, 1: 3000x)"
    )
    p.add_argument("--rpc-timeout-ms", type=float, default=100.0, help="deadline of every robot call [ms]")
    p.add_argument(
        "--camera",
        default="realsense",
        help="realsense | realsense:SERIAL | recorded:PATH.npz (a recorded world-frame cloud, replayed live)",
    )
    p.add_argument("--camera-name", default=None, help="workcell camera to use (default: the first)")
    p.add_argument("--controller", default="ours", help="registered controller: ours | ik | ...")
    p.add_argument("--bundle", default=None, help="model bundle for 'ours' (default: models/<workcell>.pt)")
    p.add_argument(
        "--dry-run", action="store_true", help="compute and show commands; send nothing to the robot"
    )
    p.add_argument("--speed-scale", type=float, default=1.0, help="multiplies the speed limits, in (0, 1]")
    p.add_argument(
        "--cloud-timeout", type=float, default=None, help="dead-man: hold on a cloud older than this [s]"
    )
    p.add_argument(
        "--heartbeat-timeout",
        type=float,
        default=None,
        help="dead-man: hold when --heartbeat-file was not touched for this long [s] (default: off)",
    )
    p.add_argument(
        "--heartbeat-file", default=None, help="file the operator's session touches as a heartbeat"
    )
    p.add_argument(
        "--target-offset",
        type=float,
        nargs=3,
        default=(0.0, 0.0, 0.0),
        metavar=("DX", "DY", "DZ"),
        help="target = flange position at start + this offset, base frame [m]",
    )
    p.add_argument("--max-ticks", type=int, default=None, help="stop after this many ticks (default: Ctrl-C)")
    p.add_argument(
        "--write-cloud", default=None, help="write a synthetic recorded cloud of the workcell here, exit"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (timings) only")


def _depth_source(args: argparse.Namespace, wc: object) -> object:
    from toolaware_core.drivers.errors import CameraError
    from toolaware_core.drivers.realsense import find_camera

    kind, _, arg = args.camera.partition(":")
    cam = find_camera(wc, args.camera_name)  # type: ignore[arg-type]
    if kind == "recorded":
        from toolaware_core.drivers.recorded import RecordedCloudSource

        return RecordedCloudSource(arg, rate_hz=cam.rate_hz)
    if kind == "realsense":
        from toolaware_core.drivers.realsense import open_realsense

        return open_realsense(wc, cam.name, serial=arg or None)  # type: ignore[arg-type]
    raise CameraError(f"--camera: got {args.camera!r}; allowed: realsense, realsense:SERIAL, recorded:PATH")


def run(args: argparse.Namespace) -> int:
    import sys

    import numpy as np

    from app.commands.sim import _controller_options
    from toolaware_core.control.registry import make_controller
    from toolaware_core.drivers.errors import DriverError
    from toolaware_core.drivers.indy import IndyConfig, IndyDriver
    from toolaware_core.drivers.real_loop import RealLoop, RealLoopConfig
    from toolaware_core.workcell import load_workcell

    wc = load_workcell(args.workcell)
    if args.write_cloud:
        from toolaware_core.drivers.synthetic import write_recorded_cloud

        print(write_recorded_cloud(wc, args.write_cloud))
        return 0
    if not args.robot_ip:
        raise DriverError("--robot-ip: missing; allowed: HOST (standard IndyDCP3 ports) or HOST:PORT")
    cfg = RealLoopConfig(
        dry_run=args.dry_run,
        speed_scale=args.speed_scale,
        cloud_timeout_s=args.cloud_timeout,
        heartbeat_timeout_s=args.heartbeat_timeout,
        max_ticks=args.max_ticks,
    )
    if args.heartbeat_timeout is not None and not args.heartbeat_file:
        raise DriverError(
            "--heartbeat-timeout needs --heartbeat-file (the file the operator's session touches)"
        )
    opts, bundle = _controller_options(args)
    ctrl = make_controller(args.controller, wc, **opts)
    depth = _depth_source(args, wc)
    robot = IndyDriver(IndyConfig(args.robot_ip, index=args.robot_index, timeout_s=args.rpc_timeout_ms / 1e3))
    log = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr))
    try:
        state = robot.connect(stream=not args.dry_run)
        log(f"connected to Indy at {args.robot_ip}: q = {np.round(np.rad2deg(state.q), 2).tolist()} deg")
        loop = RealLoop(wc, robot, depth, ctrl, cfg, heartbeat_file=args.heartbeat_file)  # type: ignore[arg-type]
        loop.start()
        assert loop.T_base_target is not None
        T = loop.T_base_target.copy()
        T[:3, 3] += np.asarray(args.target_offset, float)
        loop.set_target(T)

        def show(r: object) -> None:
            if r.tick % 25 == 0 or r.hold:  # type: ignore[attr-defined]
                q = "-" if r.q_des is None else np.round(np.rad2deg(r.q_des), 2).tolist()  # type: ignore[attr-defined]
                verb = "would send" if args.dry_run else "sent"
                log(f"tick {r.tick:5d} {r.branch:4s} {verb} q_des {q} deg"  # type: ignore[attr-defined]
                    f"{' HOLD ' + r.message if r.hold else ''} ({r.timings['tick_ms']:.2f} ms)")  # type: ignore[attr-defined]  # fmt: skip

        try:
            report = loop.run(show)
        except KeyboardInterrupt:
            report = loop.report()
    finally:
        robot.close()
        stop = getattr(depth, "stop", None)
        if stop is not None:
            stop()
    report.update(
        {
            "workcell": wc.name,
            "robot": f"indy@{args.robot_ip}",
            "camera": args.camera,
            "controller": args.controller,
            "bundle": bundle,
        }
    )
    print(json.dumps(report, indent=2, default=float))
    return 2 if report["fault"] else 0
