"""Render quality (``app.studio.client``, ``web_assets/render_quality.js``): the patched viser page, the
refusal of a bad mode, the studio serving its page (and falling back to viser's), and, under headless
Chromium (WebGL on SwiftShader), what the page does in each mode."""

from __future__ import annotations

import contextlib
import logging
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from app.studio import client
from app.studio.browser import browser_unavailable_reason
from app.studio.client import (
    RENDER_QUALITY_SCRIPT,
    SCRIPT_MARKER,
    build_client_dir,
    check_render_quality,
    patch_index_html,
    script_tag,
    stock_client_dir,
)
from app.studio.server import Studio, StudioConfig
from app.studio.util import free_port
from toolaware_core.errors import ToolawareError


@pytest.fixture(autouse=True)
def _own_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


def _page(url: str) -> bytes:
    req = urllib.request.Request(url + "/", headers={"Accept-Encoding": "identity"})
    with urllib.request.urlopen(req, timeout=10) as r:
        return bytes(r.read())


@contextlib.contextmanager
def _studio(**kw: Any) -> Iterator[Studio]:
    studio = Studio(StudioConfig(port=free_port(), live=False, train=False, **kw))
    try:
        yield studio
    finally:
        studio.close()


def test_the_script_is_in_the_web_assets_folder_and_shipped() -> None:
    assert RENDER_QUALITY_SCRIPT == Path(__file__).resolve().parents[2] / "web_assets" / "render_quality.js"
    text = RENDER_QUALITY_SCRIPT.read_text()
    assert "__toolawareRender" in text and "</script" not in text.lower()
    pyproject = (Path(__file__).resolve().parents[2] / "pyproject.toml").read_text()
    assert '"web_assets" = ["*.js"]' in pyproject  # package data of a pip install


def test_patched_page_has_the_script_before_vipers_and_is_otherwise_byte_identical() -> None:
    html = (stock_client_dir() / "index.html").read_bytes()
    for mode in ("auto", "full", "software"):
        tag = script_tag(mode)
        assert f'data-mode="{mode}"'.encode() in tag and SCRIPT_MARKER.encode() in tag
        patched = patch_index_html(html, tag)
        i = patched.index(tag)
        assert patched.count(tag) == 1
        assert patched.lower().index(b"<script") == i  # the first script of the page is ours
        assert patched[:i].rstrip().lower().endswith(b"<head>")
        assert patched[:i] + patched[i + len(tag) :] == html


def test_a_page_without_head_or_a_script_that_ends_early_is_refused() -> None:
    with pytest.raises(ToolawareError, match="no <head>"):
        patch_index_html(b"<html><script>x()</script><head></head></html>", b"<script></script>")
    with pytest.raises(ToolawareError, match="no <head>"):
        patch_index_html(b"<html><body></body></html>", b"<script></script>")
    with pytest.raises(ToolawareError, match="</script"):
        script_tag("auto", "alert('</script>')")


@pytest.mark.parametrize("bad", ["fast", "", "Auto", None, 1])
def test_an_invalid_render_quality_is_refused_naming_the_allowed_values(bad: object) -> None:
    msg = f"render_quality: got {bad!r}; allowed: auto, full, software"
    with pytest.raises(ToolawareError) as e:
        check_render_quality(bad)
    assert str(e.value) == msg
    with pytest.raises(ToolawareError, match="allowed: auto, full, software"):
        StudioConfig(render_quality=bad)  # type: ignore[arg-type]
    with pytest.raises(ToolawareError, match="allowed: auto, full, software"):
        script_tag(bad)  # type: ignore[arg-type]


def test_the_commands_take_render_quality_and_refuse_a_bad_one(capsys: pytest.CaptureFixture[str]) -> None:
    from app.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["studio"]).render_quality == "auto"
    assert parser.parse_args(["studio", "--render-quality", "full"]).render_quality == "full"
    assert parser.parse_args(["bench", "studio", "--render-quality", "software"]).render_quality == "software"
    with pytest.raises(SystemExit):
        parser.parse_args(["studio", "--render-quality", "fast"])
    assert "choose from 'auto', 'full', 'software'" in capsys.readouterr().err


def test_client_dir_copies_the_build_folder_and_is_reused(tmp_path: Path) -> None:
    stock = tmp_path / "build"
    (stock / "assets").mkdir(parents=True)
    html = (
        b"<!doctype html>\n<html>\n  <head>\n    <title>V</title>\n  <script>v()</script></head>\n</html>\n"
    )
    (stock / "index.html").write_bytes(html)
    (stock / "assets" / "a.js").write_bytes(b"a()")
    cache = tmp_path / "c"
    d = build_client_dir("software", stock=stock, cache=cache)
    assert d.parent == cache and d.name.startswith("viser-")
    assert (d / "assets" / "a.js").read_bytes() == b"a()"
    assert (d / "index.html").read_bytes() == patch_index_html(html, script_tag("software"))
    mtime = (d / "index.html").stat().st_mtime_ns
    assert build_client_dir("software", stock=stock, cache=cache) == d  # reused, not rewritten
    assert (d / "index.html").stat().st_mtime_ns == mtime
    assert build_client_dir("full", stock=stock, cache=cache) != d  # another page, another folder
    assert sorted(p.name for p in cache.iterdir() if p.name.startswith(".")) == []  # no temp left


def test_a_started_studio_serves_the_patched_page() -> None:
    with _studio(render_quality="software") as studio:
        assert studio.client_root is not None
        page = _page(studio.url)
        assert page == (studio.client_root / "index.html").read_bytes()
        assert SCRIPT_MARKER.encode() in page and b'data-mode="software"' in page
        assert page == patch_index_html(
            (stock_client_dir() / "index.html").read_bytes(), script_tag("software")
        )
    with _studio() as studio:
        assert b'data-mode="auto"' in _page(studio.url)


def test_the_studio_falls_back_to_vipers_client_when_the_page_cannot_be_made(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def broken(mode: str, **kw: Any) -> Path:
        raise OSError("read-only cache")

    monkeypatch.setattr(client, "build_client_dir", broken)
    with caplog.at_level(logging.WARNING), _studio() as studio:
        assert studio.client_root is None
        assert _page(studio.url) == (stock_client_dir() / "index.html").read_bytes()
    assert "read-only cache" in caplog.text and "stock client" in caplog.text


def test_the_studio_falls_back_when_viser_no_longer_takes_the_hook(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    import app.studio.server as server_mod

    @contextlib.contextmanager
    def no_hook(root: Path) -> Iterator[list[Path]]:
        yield []  # as if viser created its HTTP server some other way

    monkeypatch.setattr(server_mod, "serving_client_from", no_hook)
    with caplog.at_level(logging.WARNING), _studio() as studio:
        assert studio.client_root is None
        assert SCRIPT_MARKER.encode() not in _page(studio.url)
    assert "no longer takes" in caplog.text


def test_the_hook_is_undone_after_the_server_is_built() -> None:
    from viser import infra

    stock_cls = infra.WebsockServer
    with _studio() as studio:
        assert studio.client_root is not None
        assert infra.WebsockServer is stock_cls
        assert isinstance(studio.server._websock_server, stock_cls)


def _render_info(url: str) -> dict[str, Any]:
    from app.studio.browser import StudioBrowser

    with StudioBrowser(url, width=1000, height=700, timeout_s=60) as br:
        deadline = time.monotonic() + 20
        info = br.render_info()
        while info["antialias"] is None and time.monotonic() < deadline:  # the 3D canvas' context
            time.sleep(0.2)
            info = br.render_info()
        info["url"] = br.page.url
        return info


@pytest.mark.slow
@pytest.mark.browser
@pytest.mark.skipif(browser_unavailable_reason() is not None, reason=str(browser_unavailable_reason()))
def test_in_headless_chromium_auto_draws_cheaper_on_swiftshader_and_full_does_not() -> None:
    with _studio() as studio:  # auto
        info = _render_info(studio.url)
        script = info["script"]
        assert script["mode"] == "auto" and script["software"] is True, info
        assert "swiftshader" in script["renderer"].lower() and "swiftshader" in info["renderer"].lower()
        assert info["antialias"] is False
        assert info["fixed_dpr"] == "0.5" and "fixedDpr=0.5" in info["url"]
        assert info["pixel_ratio"] == pytest.approx(0.5, abs=0.01)
        assert "SwiftShader" in info["badge"] and "--render-quality full" in info["badge"]
        explicit = _render_info(studio.url + "/?fixedDpr=0.75")  # e.g. --pixel-ratio 0.75: it wins
        assert explicit["antialias"] is False and explicit["fixed_dpr"] == "0.75"
        assert explicit["script"]["pixelRatioSource"] == "url"
        assert explicit["pixel_ratio"] == pytest.approx(0.75, abs=0.01)
    with _studio(render_quality="full") as studio:
        info = _render_info(studio.url)
        assert info["script"]["mode"] == "full" and info["script"]["software"] is False, info
        assert info["antialias"] is True  # as viser asks
        assert info["fixed_dpr"] is None and info["badge"] is None
