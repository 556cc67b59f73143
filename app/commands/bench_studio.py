"""``toolaware bench studio``: the studio with the live loop and a connected headless browser.

Prints one JSON object (docs/studio.md, "Measuring it"): ``stream_hz`` (live frames - critic plot and
status - that reached the page over the websocket per second; ``stream_hz_dom``: the same, counted
when the status line changed in the DOM), ``occupancy_stream_hz`` (point cloud + predicted occupancy
updates received per second), ``browser_fps`` (frames the page drew), ``control_hz`` (control ticks
per wall-clock second while the browser is connected), ``gui_event_latency_ms`` (p50, p99: from typing
a tool size in the browser to the page showing the workcell revision that follows the redrawn tool
box, with the share of the server and of each direction of the trip beside it), and how the page
drew (``render_quality`` asked, ``browser_renderer``, ``browser_software_renderer``,
``browser_antialias``, ``browser_pixel_ratio``).
"""

from __future__ import annotations

import argparse

COMMAND = ("bench", "studio")
HELP = "studio with the live loop and a headless browser: stream_hz, control_hz, GUI event latency"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from app.studio.client import RENDER_QUALITIES
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument("--seconds", type=float, default=10.0, help="length of the streaming window [s]")
    p.add_argument("--edits", type=int, default=30, help="GUI edits timed for the latency")
    p.add_argument("--scenario", default="dynamic_0.2", help="live scenario")
    p.add_argument("--render-hz", type=float, default=30.0, help="critic plot / status push rate [Hz]")
    p.add_argument("--scene-hz", type=float, default=15.0, help="robot / obstacles push rate [Hz]")
    p.add_argument("--geometry-hz", type=float, default=15.0, help="cloud / occupancy push rate [Hz]")
    p.add_argument(
        "--browser-dpr",
        type=float,
        default=None,
        help="fixed canvas pixel ratio of the page (viser's fixedDpr; default: viser's adaptive one)",
    )
    p.add_argument(
        "--render-quality",
        choices=RENDER_QUALITIES,
        default="auto",
        help="the studio's --render-quality (auto: this SwiftShader browser draws without antialiasing "
        "at pixel ratio 0.5; full: viser's defaults, the baseline)",
    )
    p.add_argument("--viewport", default="1400x900", help="browser window WIDTHxHEIGHT [px]")
    p.add_argument(
        "--screenshots", default=None, help="folder for PNGs of the Configure, Live and Train panels"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (the default output)")


def _viewport(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise SystemExit(f"--viewport: {text!r} is not WIDTHxHEIGHT (e.g. 1280x720)") from None
    if w < 320 or h < 240:
        raise SystemExit(f"--viewport: {text!r} is smaller than 320x240")
    return w, h


def run(args: argparse.Namespace) -> int:
    import contextlib
    import json
    import sys

    from app.studio.bench import bench_studio

    # viser prints its banner on stdout: keep stdout for the one JSON object
    with contextlib.redirect_stdout(sys.stderr):
        res = bench_studio(
            args.workcell,
            seconds=args.seconds,
            edits=args.edits,
            scenario=args.scenario,
            render_hz=args.render_hz,
            geometry_hz=args.geometry_hz,
            scene_hz=args.scene_hz,
            browser_dpr=args.browser_dpr,
            render_quality=args.render_quality,
            viewport=_viewport(args.viewport),
            screenshots=args.screenshots,
        )
    print(json.dumps(res, indent=2))
    return 0
