"""End to end: ``toolaware studio`` in a child process, headless Chromium through Playwright, the
Live tab: the mode toggle, Start, the critic plot receiving data, a screenshot; the default render
quality (auto) drawing cheaper on this browser's software WebGL (SwiftShader)."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.studio.browser import browser_unavailable_reason
from app.studio.util import free_port

REPO = Path(__file__).resolve().parents[2]


def _skip_reason() -> str | None:
    reason = browser_unavailable_reason()
    if reason is not None:
        return reason
    try:
        sim = importlib.import_module("toolaware_core.sim")
    except ImportError:
        return "the live runtime toolaware_core.sim is not installed"
    if not hasattr(sim, "LiveSim"):
        return "the live runtime has no LiveSim yet (issue 6)"
    return None


@pytest.mark.slow
@pytest.mark.skipif(_skip_reason() is not None, reason=str(_skip_reason()))
def test_studio_in_headless_chromium(tmp_path: Path) -> None:
    from app.studio.browser import StudioBrowser

    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "app", "studio", "--port", str(port), "--no-train", "--max-seconds", "120"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        url = ""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not url:
            line = proc.stdout.readline()
            if "Toolaware Studio: http://127.0.0.1:" in line:
                url = line.split("Toolaware Studio: ")[1].strip()
            elif not line and proc.poll() is not None:
                break
        assert url == f"http://127.0.0.1:{port}", f"studio did not print its URL (rc={proc.poll()})"
        with StudioBrowser(url, timeout_s=60) as br:
            br.click_tab("Live")
            br.click_button("Engage")
            br.page.get_by_text("Mode: Engage").wait_for()
            br.click_button("Start")
            deadline = time.monotonic() + 40
            while time.monotonic() < deadline and (br.critic_samples() < 10 or len(br.frames()) < 3):
                time.sleep(0.2)
            assert br.critic_samples() >= 10, "the critic plot received no data"
            assert len(br.frames()) >= 3
            time.sleep(0.5)
            # V_body (blue) or V_tool (orange) stroke pixels beyond the two legend squares (~40 px each)
            drawn = max(br.plot_has_curve(rgb=(31, 119, 180)), br.plot_has_curve(rgb=(255, 127, 14)))
            assert drawn > 150, f"no critic curve drawn in the plot ({drawn} px)"
            # the default render quality (auto) on this browser's SwiftShader: no MSAA, pixel ratio 0.5
            render = br.render_info()
            assert render["script"] is not None, "the studio served viser's page without its script"
            assert render["script"]["software"] is True and render["antialias"] is False, render
            assert render["fixed_dpr"] == "0.5"
            out = Path(os.environ.get("TOOLAWARE_SCREENSHOT_DIR", tmp_path)) / "studio_e2e.png"
            br.screenshot(out)
            assert out.stat().st_size > 10_000
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
