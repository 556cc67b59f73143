"""Headless Chromium driving the studio (Playwright): the end-to-end test and ``toolaware bench studio``.

Uses Debian's ``/usr/bin/chromium`` with WebGL on SwiftShader (flags from DESIGN.md). The probes run in
the page, so the numbers are what the browser received, not what the server sent:

- a hook on the viser client's websocket worker (installed before the page's scripts run) records when
  each batch of server messages reached the page's main thread, and the live frame, occupancy frame
  and workcell revision numbers it carries (parsed from the status line's markdown update); the
  client applies a batch on its next animation frame (or at once for a GUI-only batch);
- a MutationObserver on the status line records when each of those numbers appeared in the DOM
  (applied and shown; React commits at most once per animation frame, so several received frames can
  collapse into one DOM change);
- a wrapper of ``requestAnimationFrame`` and the WebGL draw calls counts the frames the page drew;
- :meth:`StudioBrowser.render_info` reads how the page draws the 3D view: the decision of the studio's
  render-quality script (``window.__toolawareRender``) and the 3D canvas' own WebGL renderer,
  antialiasing and pixel ratio.
"""

from __future__ import annotations

import importlib
import shutil
from pathlib import Path
from types import TracebackType
from typing import Any

CHROMIUM_FLAGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def find_chromium() -> str | None:
    """Path of a Chromium executable, or None."""
    for name in ("/usr/bin/chromium", "chromium", "chromium-browser"):
        p = shutil.which(name) if not name.startswith("/") else (name if Path(name).is_file() else None)
        if p:
            return p
    return None


def browser_unavailable_reason() -> str | None:
    """Why the headless browser cannot run here (no Chromium, no Playwright), or None when it can."""
    if find_chromium() is None:
        return "chromium is not installed (apt-get install chromium)"
    try:
        importlib.import_module("playwright.sync_api")
    except ImportError:
        return "playwright is not installed"
    return None


_NET_JS = """
(() => {
  const st = {live: [], occ: [], revs: [], plot: [], drawn: [], draws: 0, longMs: 0};
  window.__taNet = st;
  try {  // main-thread tasks over 50 ms (the page cannot react to anything while one runs)
    new PerformanceObserver((l) => { for (const e of l.getEntries()) st.longMs += e.duration; })
      .observe({type: 'longtask', buffered: false});
  } catch (e) { st.longMs = -1; }
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((t) => {
    if (st.draws > 0) st.drawn.push(performance.now());
    st.draws = 0;
    cb(t);
  });
  for (const C of [window.WebGL2RenderingContext, window.WebGLRenderingContext]) {
    if (!C) continue;
    for (const n of ['drawArrays', 'drawElements', 'drawArraysInstanced', 'drawElementsInstanced']) {
      const o = C.prototype[n];
      if (o) C.prototype[n] = function (...a) { st.draws++; return o.apply(this, a); };
    }
  }
  const desc = Object.getOwnPropertyDescriptor(Worker.prototype, 'onmessage');
  Object.defineProperty(Worker.prototype, 'onmessage', {
    configurable: true,
    get() { return desc.get.call(this); },
    set(fn) {
      this.addEventListener('message', (e) => {
        const d = e.data;
        if (!d || d.type !== 'message_batch') return;
        const now = performance.now();
        for (const m of d.messages) {
          if (m.type !== 'GuiUpdateMessage' || !m.updates) continue;
          if ('data' in m.updates) st.plot.push(now);
          const c = m.updates._markdown ?? m.updates.content;
          if (typeof c !== 'string') continue;
          const f = /live frame (\\d+)/.exec(c), o = /occupancy frame (\\d+)/.exec(c), r = /rev (\\d+)/.exec(c);
          const add = (a, x) => { if (x && (!a.length || a[a.length - 1][1] !== +x[1])) a.push([now, +x[1]]); };
          add(st.live, f);
          add(st.occ, o);
          add(st.revs, r);
        }
      });
      desc.set.call(this, fn);
    },
  });
})();
"""

_PROBE_JS = """
() => {
  if (window.__ta) return;
  const st = {frames: [], revs: [], occ: []};
  window.__ta = st;
  const scan = () => {
    const txt = document.body.innerText;
    const f = /live frame (\\d+)/.exec(txt);
    const r = /rev (\\d+)/.exec(txt);
    const o = /occupancy frame (\\d+)/.exec(txt);
    const now = performance.now();
    if (f && (st.frames.length === 0 || st.frames[st.frames.length - 1][1] !== +f[1])) st.frames.push([now, +f[1]]);
    if (o && (st.occ.length === 0 || st.occ[st.occ.length - 1][1] !== +o[1])) st.occ.push([now, +o[1]]);
    if (r && (st.revs.length === 0 || st.revs[st.revs.length - 1][1] !== +r[1])) {
      st.revs.push([now, +r[1]]);
      if (st.onrev) st.onrev();
    }
  };
  new MutationObserver(scan).observe(document.body, {subtree: true, childList: true, characterData: true});
  scan();
}
"""

_EDIT_JS = """
([inputId, value, timeoutMs]) => new Promise((resolve) => {
  // resolved by the status line's MutationObserver (no polling loop competing for the main thread)
  const st = window.__ta;
  const rev0 = st.revs.length ? st.revs[st.revs.length - 1][1] : -1;
  const input = document.getElementById(inputId);
  const setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, 'value').set;
  let t0 = 0;
  const timer = setTimeout(() => { st.onrev = null; resolve([-1, -1, performance.timeOrigin + t0]); }, timeoutMs);
  st.onrev = () => {
    const last = st.revs[st.revs.length - 1];
    if (!last || last[1] === rev0 || last[0] < t0) return;
    st.onrev = null;
    clearTimeout(timer);
    const net = window.__taNet ? window.__taNet.revs.find(x => x[1] === last[1] && x[0] >= t0) : null;
    resolve([last[0] - t0, net ? net[0] - t0 : -1, performance.timeOrigin + t0]);
  };
  t0 = performance.now();
  setter.call(input, String(value));
  input.dispatchEvent(new Event('input', {bubbles: true}));
})
"""


_RENDER_JS = """
() => {
  // the 3D view's canvas (three.js marks its own); getContext returns its existing context
  const c = document.querySelector('canvas[data-engine]');
  let gl = null;
  if (c) { try { gl = c.getContext('webgl2') || c.getContext('webgl'); } catch (e) { gl = null; } }
  let renderer = null;
  if (gl) {
    const ext = gl.getExtension('WEBGL_debug_renderer_info');
    renderer = String(gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
  }
  const w = c ? c.getBoundingClientRect().width : 0;
  return {
    script: window.__toolawareRender ?? null,
    renderer,
    antialias: gl ? gl.getContextAttributes().antialias : null,
    pixel_ratio: c && w > 0 ? c.width / w : null,
    fixed_dpr: new URLSearchParams(location.search).get('fixedDpr'),
    badge: document.getElementById('toolaware-render-badge')?.innerText ?? null,
  };
}
"""


class StudioBrowser:
    """A headless Chromium page on the studio (context manager).

    Raises:
        RuntimeError: no Chromium executable was found.
    """

    def __init__(self, url: str, *, width: int = 1400, height: int = 900, timeout_s: float = 90.0) -> None:
        self.url = url
        self.size = (width, height)
        self.timeout_ms = timeout_s * 1000
        self._pw: Any = None
        self.browser: Any = None
        self.page: Any = None

    def __enter__(self) -> StudioBrowser:
        from playwright.sync_api import sync_playwright

        exe = find_chromium()
        if exe is None:
            raise RuntimeError("no chromium executable (install Debian's chromium)")
        self._pw = sync_playwright().start()
        self.browser = self._pw.chromium.launch(executable_path=exe, args=list(CHROMIUM_FLAGS))
        self.page = self.browser.new_page(viewport={"width": self.size[0], "height": self.size[1]})
        self.page.set_default_timeout(self.timeout_ms)
        self.page.add_init_script(_NET_JS)
        self.page.goto(self.url)
        self.wait_for_scene()
        self.page.evaluate(_PROBE_JS)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.browser is not None:
            self.browser.close()
        if self._pw is not None:
            self._pw.stop()

    def wait_for_scene(self) -> None:
        """Wait until the GUI is connected (status line) and the WebGL canvas exists."""
        self.page.get_by_text("rev ", exact=False).first.wait_for()
        self.page.locator("canvas").first.wait_for()
        self.dismiss_notifications()

    def dismiss_notifications(self) -> None:
        """Hide toasts such as "Software WebGL rendering detected" (they cover the view); CSS only,
        the page's own state is untouched."""
        self.page.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")

    def click_tab(self, name: str) -> None:
        """Open the tab called ``name``."""
        self.page.get_by_role("tab", name=name).click()

    def click_button(self, name: str) -> None:
        """Click the (first visible) button called ``name``."""
        self.page.get_by_role("button", name=name, exact=True).first.click()

    def received(self, what: str = "live") -> list[tuple[float, int]]:
        """(browser time [ms], number) for every ``live`` frame, ``occ`` (occupancy) frame or ``revs``
        (workcell revision) that reached the page's main thread over the websocket."""
        return [(float(t), int(n)) for t, n in self.page.evaluate(f"() => window.__taNet.{what}")]

    def drawn_frames(self) -> list[float]:
        """Browser times [ms] of the animation frames in which the page issued WebGL draw calls."""
        return [float(t) for t in self.page.evaluate("() => window.__taNet.drawn")]

    def long_task_ms(self) -> float:
        """Total time of the page's main-thread tasks longer than 50 ms so far [ms] (-1: unsupported)."""
        return float(self.page.evaluate("() => window.__taNet.longMs"))

    def frames(self) -> list[tuple[float, int]]:
        """(browser time [ms], live frame number) for every frame the page showed."""
        return [(float(t), int(n)) for t, n in self.page.evaluate("() => window.__ta.frames")]

    def occupancy_frames(self) -> list[tuple[float, int]]:
        """(browser time [ms], occupancy frame number) for every cloud + occupancy update the page showed."""
        return [(float(t), int(n)) for t, n in self.page.evaluate("() => window.__ta.occ")]

    def render_info(self) -> dict[str, Any]:
        """How the page draws the 3D view: ``script`` (``window.__toolawareRender`` of the studio's
        render-quality script, None without it), the WebGL ``renderer`` and ``antialias`` of the 3D
        canvas' context, its effective ``pixel_ratio`` (drawing-buffer px per CSS px, now),
        ``fixed_dpr`` (the URL's, None: adaptive) and the ``badge`` text (None: no badge)."""
        return dict(self.page.evaluate(_RENDER_JS))

    def critic_samples(self) -> int:
        """The critic sample count the page shows (0 before the first frame)."""
        import re

        m = re.search(r"critic samples (\d+)", self.page.inner_text("body"))
        return int(m.group(1)) if m else 0

    def edit_latency_ms(
        self, label: str, value: float, timeout_ms: float = 5000.0
    ) -> tuple[float, float, float]:
        """Type ``value`` into the number field labelled ``label`` (its first component) and return
        (shown, received) [ms] and the Unix time of the input [s]: the time until the next workcell
        revision (sent after the scene update) appeared in the page's DOM (applied with the scene update,
        on the same animation frame), and until it reached the page over the websocket; -1 when it
        did not arrive within ``timeout_ms``."""
        input_id = self.page.get_by_text(label, exact=True).first.get_attribute("for")
        shown, rx, t_input_ms = self.page.evaluate(_EDIT_JS, [input_id, value, timeout_ms])
        return float(shown), float(rx), float(t_input_ms) / 1000

    def plot_has_curve(self, title: str = "Safety critic", rgb: tuple[int, int, int] = (31, 119, 180)) -> int:
        """Pixels of colour ``rgb`` (the V_body stroke) in the uPlot under ``title``: > 0 once drawn."""
        import io

        import numpy as np
        from PIL import Image

        box = self.page.locator(".uplot", has_text=title).first
        img = np.asarray(Image.open(io.BytesIO(box.screenshot())).convert("RGB")).astype(int)
        return int((np.abs(img - np.array(rgb)).sum(axis=-1) < 40).sum())

    def screenshot(self, path: Path | str) -> None:
        """Save a PNG of the page."""
        self.page.screenshot(path=str(path))
