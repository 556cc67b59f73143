"""The measurement behind ``toolaware bench studio`` (see that command's docstring)."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from app.studio.browser import StudioBrowser
from app.studio.server import Studio, StudioConfig
from app.studio.util import free_port


def _tick(live: Any) -> int:
    snap = live.sim.snapshot() if live.sim is not None else None
    return int(snap.tick) if snap is not None else 0


def _rate(events: list[tuple[float, int]]) -> float:
    """Events per second between the first and the last one (browser clock in ms)."""
    span_s = (events[-1][0] - events[0][0]) / 1000 if len(events) > 1 else 0.0
    return (len(events) - 1) / span_s if span_s > 0 else 0.0


def _pct(xs: list[float], q: float) -> float | None:
    return round(float(np.percentile(xs, q)), 2) if xs else None


def _dpr_source(render: dict[str, Any]) -> str:
    """Where the page's canvas pixel ratio came from: the render quality, the URL, or viser's
    adaptive one."""
    script = render["script"] or {}
    if render["fixed_dpr"] is None:
        return "adaptive (viser)"
    return "render quality" if script.get("pixelRatioSource") == "render quality" else "url (--browser-dpr)"


def bench_studio(
    workcell: str | Path,
    *,
    seconds: float = 10.0,
    edits: int = 30,
    scenario: str = "dynamic_0.2",
    render_hz: float = 30.0,
    geometry_hz: float = 15.0,
    scene_hz: float = 15.0,
    browser_dpr: float | None = None,
    render_quality: str = "auto",
    viewport: tuple[int, int] = (1400, 900),
    screenshots: str | Path | None = None,
    first_frame_timeout_s: float = 90.0,
) -> dict[str, Any]:
    """Run the studio live with a headless browser and measure it; returns the JSON-able result.

    ``browser_dpr``: a fixed canvas pixel ratio for the page (``StudioConfig.pixel_ratio``, i.e.
    ``toolaware studio --pixel-ratio``; None: viser's adaptive ratio, 0.75 to 1 of the device's, the
    default a user gets); ``render_quality``: ``StudioConfig.render_quality`` (``auto``: on this
    headless Chromium, whose WebGL runs on SwiftShader, the page draws without antialiasing at pixel
    ratio 0.5 unless ``browser_dpr`` fixes one; ``full``: viser's defaults); ``viewport``: the browser
    window (width, height) [px]."""
    runs_tmp = Path(tempfile.mkdtemp(prefix="toolaware-bench-runs-"))
    studio = Studio(
        StudioConfig(
            workcell=Path(workcell),
            port=free_port(),
            render_hz=render_hz,
            geometry_hz=geometry_hz,
            scene_hz=scene_hz,
            pixel_ratio=browser_dpr,
            render_quality=render_quality,
            train=screenshots is not None,
            runs_dir=runs_tmp,
            extra={"scenario": scenario},
        )
    )
    shots = Path(screenshots) if screenshots is not None else None
    try:
        live = studio.live
        assert live is not None
        if shots is not None:  # the Configure panel before anything runs, with one placed obstacle
            shots.mkdir(parents=True, exist_ok=True)
            studio.configure.add_obstacle("cylinder", np.array([0.55, 0.25, 0.0]))
            with StudioBrowser(studio.url) as br:
                time.sleep(2.0)
                br.screenshot(shots / "studio_configure.png")
            studio.editor.undo()
        # A: the live loop alone (no browser connected)
        live.start()
        if not live.worker.idle(first_frame_timeout_s) or live.sim is None:
            raise RuntimeError("the live loop did not start")
        time.sleep(1.0)
        tick_a, wall_a = _tick(live), time.monotonic()
        time.sleep(min(5.0, seconds))
        control_hz_alone = (_tick(live) - tick_a) / (time.monotonic() - wall_a)
        # B: a browser connected, streaming the Live tab
        t_load = time.monotonic()
        with StudioBrowser(studio.url, width=viewport[0], height=viewport[1]) as br:
            load_s = time.monotonic() - t_load
            br.click_tab("Live")
            deadline = time.monotonic() + first_frame_timeout_s
            while not br.frames() and time.monotonic() < deadline:
                time.sleep(0.1)
            if not br.frames():
                raise RuntimeError(f"no live frame reached the browser within {first_frame_timeout_s} s")
            time.sleep(1.0)  # settle
            tick0, wall0, pushed0 = _tick(live), time.monotonic(), live.frames
            geo0, sc0 = live.geometry_frames, live.scene_frames
            f0, o0 = len(br.frames()), len(br.occupancy_frames())
            r0, ro0, d0 = len(br.received("live")), len(br.received("occ")), len(br.drawn_frames())
            long0 = br.long_task_ms()
            for _ in tqdm(range(int(seconds * 10)), desc="streaming", unit="x0.1s", leave=False):
                time.sleep(0.1)
            tick1, wall1, pushed1 = _tick(live), time.monotonic(), live.frames
            render = br.render_info()  # after the stream: viser's adaptive pixel ratio has settled
            long_share = (br.long_task_ms() - long0) / 1e3 / (wall1 - wall0) if long0 >= 0 else -1.0
            geo1, sc1 = live.geometry_frames, live.scene_frames
            render_ms = list(live.render_ms)[-max(1, pushed1 - pushed0) :]
            frames = br.frames()[f0:]
            rx = br.received("live")[r0:]
            rx_occ = br.received("occ")[ro0:]
            drawn = br.drawn_frames()[d0:]
            stream_hz_dom = _rate(frames)
            occupancy_hz_dom = _rate(br.occupancy_frames()[o0:])
            stream_hz = _rate(rx)
            occupancy_hz = _rate(rx_occ)
            browser_fps = _rate([(t, 0) for t in drawn])
            # every frame the server pushed in the window reached the page (frame numbers are consecutive)
            n_rx = {n for _, n in rx}
            missed = sum(1 for n in range(min(n_rx, default=0), max(n_rx, default=-1) + 1) if n not in n_rx)
            control_hz = (tick1 - tick0) / (wall1 - wall0)
            pushed_hz = (pushed1 - pushed0) / (wall1 - wall0)
            br.click_tab("Configure")
            lat: list[float] = []
            lat_rx: list[float] = []
            t_inputs: list[float] = []
            timeouts = 0
            n_handled0 = len(studio.configure.binder.handle_ms)
            base = studio.editor.workcell.tool.default.size[0]
            for i in tqdm(range(edits), desc="gui edits", leave=False):
                v = round(base + (0.01 if i % 2 == 0 else 0.0), 4)
                ms, ms_rx, t_in = br.edit_latency_ms("Box size [m]", v)
                t_inputs.append(t_in)
                if ms < 0:
                    timeouts += 1
                else:
                    lat.append(ms)
                    if ms_rx >= 0:
                        lat_rx.append(ms_rx)
            tick2, wall2 = _tick(live), time.monotonic()
            server_ms = list(studio.configure.binder.handle_ms)[n_handled0:]
            walls = list(studio.configure.binder.handle_wall)[n_handled0:]
            # page -> server (input to the server's handler) and server -> page (handler end to receipt)
            up_ms = [(w0 - ti) * 1e3 for ti, (w0, _) in zip(t_inputs, walls, strict=False)]
            down_ms = [
                ti * 1e3 + rx - w1 * 1e3
                for ti, (_, w1), rx in zip(t_inputs, walls, lat_rx, strict=False)
                if len(lat_rx) == len(t_inputs)
            ]
            if shots is not None:
                br.click_tab("Live")
                time.sleep(1.5)
                br.screenshot(shots / "studio_live.png")
                br.click_tab("Train")
                time.sleep(1.0)
                br.screenshot(shots / "studio_train.png")
            samples = br.critic_samples()
    finally:
        studio_client = studio.client_root
        studio.close()
        shutil.rmtree(runs_tmp, ignore_errors=True)
    script = render["script"]
    return {
        "stream_hz": round(stream_hz, 2),
        "occupancy_stream_hz": round(occupancy_hz, 2),
        "stream_hz_dom": round(stream_hz_dom, 2),
        "occupancy_stream_hz_dom": round(occupancy_hz_dom, 2),
        "browser_fps": round(browser_fps, 2),
        "browser_long_task_share": round(long_share, 3),
        "stream_frames_missed": missed,
        "control_hz": round(control_hz, 2),
        "control_hz_during_edits": round((tick2 - tick1) / (wall2 - wall1), 2),
        "control_hz_without_browser": round(control_hz_alone, 2),
        "gui_event_latency_ms": {
            "p50": _pct(lat, 50),
            "p99": _pct(lat, 99),
            "n": len(lat),
            "timeouts": timeouts,
        },
        "gui_event_received_ms": {"p50": _pct(lat_rx, 50), "p99": _pct(lat_rx, 99), "n": len(lat_rx)},
        "gui_event_server_ms": {"p50": _pct(server_ms, 50), "p99": _pct(server_ms, 99), "n": len(server_ms)},
        "gui_event_to_server_ms": {"p50": _pct(up_ms, 50), "p99": _pct(up_ms, 99)},
        "gui_event_from_server_ms": {"p50": _pct(down_ms, 50), "p99": _pct(down_ms, 99)},
        "server_push_hz": round(pushed_hz, 2),
        "server_frame_ms": {"p50": _pct(render_ms, 50), "p99": _pct(render_ms, 99), "n": len(render_ms)},
        "server_occupancy_push_hz": round((geo1 - geo0) / (wall1 - wall0), 2),
        "server_scene_push_hz": round((sc1 - sc0) / (wall1 - wall0), 2),
        "render_hz": render_hz,
        "geometry_hz": geometry_hz,
        "scene_hz": scene_hz,
        "browser_dpr": browser_dpr if browser_dpr is not None else "not fixed (adaptive, or render quality)",
        "render_quality": render_quality,
        "render_quality_served": studio_client is not None,
        "browser_renderer": render["renderer"],
        "browser_software_renderer": script.get("software") if script else None,
        "browser_antialias": render["antialias"],
        "browser_pixel_ratio": round(render["pixel_ratio"], 3) if render["pixel_ratio"] else None,
        "browser_pixel_ratio_source": _dpr_source(render),
        "viewport": list(viewport),
        "stream_window_s": seconds,
        "frames_received": len(rx),
        "critic_samples_shown": samples,
        "first_page_load_s": round(load_s, 2),
        "scenario": scenario,
        "workcell": str(workcell),
        "cpu_count": os.cpu_count(),
        "browser": "headless chromium, WebGL on SwiftShader (software)",
    }
