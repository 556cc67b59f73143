"""Fixtures of the studio tests: a viser server on a free loopback port (no browser)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import viser

from app.studio.configure_panel import ConfigurePanel
from app.studio.editor import WorkcellEditor
from app.studio.scene import WorkcellScene
from app.studio.util import free_port
from toolaware_core.workcell import Workcell


@pytest.fixture
def viser_server() -> Iterator[viser.ViserServer]:
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def configure(viser_server: viser.ViserServer, tiny_workcell: Workcell, tmp_path: Path) -> ConfigurePanel:
    editor = WorkcellEditor(tiny_workcell)
    scene = WorkcellScene(viser_server)
    tab = viser_server.gui.add_tab_group().add_tab("Configure")
    return ConfigurePanel(viser_server, tab, editor, scene, workcells_dir=tmp_path)
