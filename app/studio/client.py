"""The studio's copy of the viser web client: viser's page with the render-quality script in front.

A robot PC's browser often has no GPU: WebGL then runs on a software renderer (SwiftShader, llvmpipe)
and drawing the 3D view takes most of the page's time (docs/studio.md, "Where the time goes").
``web_assets/render_quality.js`` detects that in the page and draws cheaper (no antialiasing, canvas
pixel ratio 0.5). It has to run before viser's client script, so the studio serves its own
``index.html``: viser's, byte for byte, with one ``<script>`` inserted at the start of ``<head>``.

viser (1.1.1) starts its HTTP server inside ``ViserServer.__init__``, with the client's build folder
as the root. :func:`serving_client_from` points that root at the generated folder while the server
is constructed; if viser changed so that the hook no longer applies, the stock client is served and a
warning is logged: the studio works, only without the adapted rendering.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import re
import shutil
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from toolaware_core.errors import ToolawareError

log = logging.getLogger(__name__)

RENDER_QUALITIES = ("auto", "full", "software")
"""``StudioConfig.render_quality`` values: ``auto`` (draw cheaper when the page's WebGL renderer is a
software one), ``full`` (viser's defaults), ``software`` (draw cheaper whatever the renderer)."""

WEB_ASSETS_DIR = Path(__file__).resolve().parents[2] / "web_assets"
"""The project's web assets: ``web_assets/`` of the checkout, or of site-packages (a pip install ships
it beside ``app/``)."""

RENDER_QUALITY_SCRIPT = WEB_ASSETS_DIR / "render_quality.js"

SCRIPT_MARKER = 'data-toolaware="render-quality"'
"""Attribute of the injected ``<script>`` tag (how a page, or a test, recognises it)."""

_HEAD_RE = re.compile(rb"<head(?:\s[^>]*)?>", re.IGNORECASE)
_hook_lock = threading.Lock()


def check_render_quality(value: object) -> str:
    """``value`` if it is one of :data:`RENDER_QUALITIES`.

    Raises:
        ToolawareError: any other value.
    """
    if not isinstance(value, str) or value not in RENDER_QUALITIES:
        raise ToolawareError(f"render_quality: got {value!r}; allowed: {', '.join(RENDER_QUALITIES)}")
    return value


def describe_render_quality(mode: str, served: bool = True) -> str:
    """One line for the console: what ``mode`` does in the browser (``served``: False when the stock
    client is served, without the render-quality script)."""
    if not served:
        return f"{mode} not applied (viser's stock client is served: see the warning above)"
    return {
        "auto": "auto (a browser whose WebGL has no GPU draws without antialiasing, at pixel ratio 0.5 "
        "unless the URL fixes one; --render-quality full turns this off)",
        "software": "software (the browser draws without antialiasing, at pixel ratio 0.5 unless the URL "
        "fixes one, whatever its renderer)",
        "full": "full (viser's defaults: antialiasing, adaptive pixel ratio)",
    }[check_render_quality(mode)]


def stock_client_dir() -> Path:
    """viser's own client build folder (the one ``ViserServer`` serves)."""
    import viser

    return Path(viser.__file__).resolve().parent / "client" / "build"


def script_tag(mode: str, script: str | None = None) -> bytes:
    """The ``<script>`` element inserted into the page: ``render_quality.js`` inline (it must run
    before viser's script, without a request of its own), the mode in ``data-mode``.

    Raises:
        ToolawareError: a bad ``mode``, or a script that would end the element early.
    """
    check_render_quality(mode)
    text = RENDER_QUALITY_SCRIPT.read_text(encoding="utf-8") if script is None else script
    if "</script" in text.lower():
        raise ToolawareError(
            f"{RENDER_QUALITY_SCRIPT.name}: got a '</script' inside; allowed: none (inlined)"
        )
    return f'<script {SCRIPT_MARKER} data-mode="{mode}">\n{text}</script>'.encode()


def patch_index_html(html: bytes, tag: bytes) -> bytes:
    """``html`` with ``tag`` inserted right after its ``<head>`` tag, before any other element (so
    before viser's first ``<script>``); every other byte unchanged.

    Raises:
        ToolawareError: no ``<head>`` tag before the first ``<script>``.
    """
    m = _HEAD_RE.search(html)
    first_script = html.lower().find(b"<script")
    if m is None or (0 <= first_script < m.start()):
        raise ToolawareError("viser's index.html: got no <head> before its first <script>; allowed: one")
    return html[: m.end()] + tag + html[m.end() :]


def _cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "toolaware" / "viser-client"


def build_client_dir(mode: str, *, stock: Path | None = None, cache: Path | None = None) -> Path:
    """The folder to serve for ``mode``: a copy of viser's build folder with the patched ``index.html``.

    Kept under the per-user cache (``$XDG_CACHE_HOME/toolaware/viser-client``, else the temp folder)
    in a subfolder named by viser's version and a hash of the patched page, so a new viser or script
    makes a new one and an existing one is reused; written to a temporary folder first and renamed,
    so concurrent studios never see a half-written copy.

    Raises:
        ToolawareError: viser's page cannot be patched (see :func:`patch_index_html`).
        OSError: no cache folder could be written.
    """
    import viser

    stock = stock_client_dir() if stock is None else stock
    html = patch_index_html((stock / "index.html").read_bytes(), script_tag(mode))
    key = f"viser-{getattr(viser, '__version__', 'unknown')}-{hashlib.sha256(html).hexdigest()[:16]}"
    roots = (
        [cache]
        if cache is not None
        else [_cache_root(), Path(tempfile.gettempdir()) / f"toolaware-{os.getuid()}"]
    )
    err: OSError | None = None
    for root in roots:
        target = root / key
        try:
            if (target / "index.html").is_file() and (target / "index.html").read_bytes() == html:
                return target
            root.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=root))
            try:
                for src in stock.rglob("*"):
                    rel = src.relative_to(stock)
                    if src.is_dir():
                        (tmp / rel).mkdir(parents=True, exist_ok=True)
                    elif rel != Path("index.html"):
                        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                        shutil.copy2(src, tmp / rel)
                (tmp / "index.html").write_bytes(html)
                if target.exists():  # a stale copy under the same key (interrupted write): replace it
                    shutil.rmtree(target, ignore_errors=True)
                try:
                    tmp.rename(target)
                except OSError:
                    if not (target / "index.html").is_file():  # not another studio winning the race
                        raise
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            return target
        except OSError as e:
            err = e
    assert err is not None
    raise err


@contextlib.contextmanager
def serving_client_from(root: Path) -> Iterator[list[Path]]:
    """While the block constructs a ``viser.ViserServer``, make its HTTP server serve ``root``
    instead of viser's client build folder.

    viser's ``ViserServer.__init__`` creates ``viser.infra.WebsockServer(...,
    http_server_root=<viser>/client/build)`` and starts it at once (the server thread reads the root
    when it starts); for the block, ``viser.infra.WebsockServer`` is a subclass that swaps that root.
    Yields a list that receives the root each time the swap happened (empty: the hook did not apply,
    e.g. a viser that creates its server differently). One block at a time (process-wide lock).
    """
    from viser import infra

    stock_cls: Any = infra.WebsockServer
    stock = stock_client_dir()
    swapped: list[Path] = []

    class _StudioWebsockServer(stock_cls):  # type: ignore[misc]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            given = kwargs.get("http_server_root")
            if given is not None and Path(given).resolve() == stock:
                kwargs["http_server_root"] = root
                swapped.append(root)
            super().__init__(*args, **kwargs)

    with _hook_lock:
        infra.WebsockServer = _StudioWebsockServer  # type: ignore[misc]
        try:
            yield swapped
        finally:
            infra.WebsockServer = stock_cls  # type: ignore[misc]


def served_root(server: Any) -> Path | None:
    """The folder the HTTP server of the viser ``server`` serves (None if it cannot be told)."""
    ws = getattr(server, "_websock_server", None)
    root = getattr(ws, "_http_server_root", None)
    return Path(root) if root is not None else None


def prepare_client(mode: str) -> Path | None:
    """The folder to serve for ``mode`` (None: viser's stock client), never raising: when the page
    cannot be prepared, a warning is logged and the stock client is used."""
    check_render_quality(mode)
    try:
        return build_client_dir(mode)
    except (OSError, ToolawareError) as e:
        log.warning("render quality %r not applied, serving viser's stock client: %s", mode, e)
        return None
