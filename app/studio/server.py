"""Puts the studio together: one viser server, one :class:`WorkcellEditor`, three tabs.

The GUI thread only edits the workcell and sends commands. The live loop (physics, perception,
control) runs in the runtime's own thread; a render thread of the live panel copies its latest
snapshot into the scene at a fixed rate. Training runs as a child process under the job manager.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import viser

from app.studio.client import check_render_quality, prepare_client, served_root, serving_client_from
from app.studio.configure_panel import ConfigurePanel
from app.studio.editor import WorkcellEditor
from app.studio.scene import WorkcellScene
from app.studio.status import StatusBar
from toolaware_core.errors import ToolawareError
from toolaware_core.workcell import load_workcell
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

if TYPE_CHECKING:
    from app.service.real_session import RealSessionOptions

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StudioConfig:
    """How the studio starts."""

    workcell: Path = DEFAULT_WORKCELL_PATH
    """Workcell YAML loaded at start."""
    host: str = "127.0.0.1"
    """Interface to bind; loopback by default (nothing outside this machine can connect)."""
    port: int = 8080
    """TCP port of the web app."""
    render_hz: float = 30.0
    """Rate at which the live panel pushes the critic plot and the status to the browser [Hz]
    (GUI-only updates: the browser applies them without redrawing the 3D view)."""
    geometry_hz: float = 15.0
    """Rate of the point cloud and occupancy updates [Hz] (sent with a scene update: at most
    ``scene_hz``)."""
    scene_hz: float = 15.0
    """Rate of the scene updates (robot pose, target, obstacles) [Hz]; each makes the browser redraw
    the 3D view, the costliest work of a software-WebGL browser (docs/studio.md)."""
    live: bool = True
    """Build the Live panel (needs the runtime, ``toolaware_core.sim``)."""
    train: bool = True
    """Build the Train panel (needs the job manager, ``toolaware_core.jobs``)."""
    runs_dir: Path | None = None
    """Where training jobs keep their records (default: the job manager's ``runs/``)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Options passed through to the live panel (e.g. ``scenario``)."""
    api_port: int | None = None
    """Also serve the headless REST/WebSocket API (``app.service``) in this process on this port
    (0: a free port; None: no API). It shares the studio's job manager."""
    api_token: str | None = None
    """Bearer token of the API (required when ``host`` is not loopback)."""
    pixel_ratio: float | None = None
    """Fixed canvas pixel ratio of the 3D view, put in the printed URL (viser's ``?fixedDpr=``); None:
    viser's adaptive one (0.75-1 x the screen's). A browser without a GPU draws the view in software,
    and a lower ratio (0.5: a quarter of the pixels) keeps it responsive (docs/studio.md)."""
    real: RealSessionOptions | None = None
    """Drive a REAL robot in the Live panel (``toolaware studio --robot indy ...``) instead of the
    MuJoCo simulation: ``app.studio.real_source.RealSource`` over the service's real-loop session
    (dry run by default). None: the simulation."""
    render_quality: str = "auto"
    """How the browser draws the 3D view (``app.studio.client``, docs/studio.md "Render quality"):
    ``auto`` draws cheaper (no antialiasing, canvas pixel ratio 0.5 unless ``pixel_ratio`` fixes one)
    when the page's WebGL renderer is a software one (SwiftShader, llvmpipe, ...) and changes nothing
    on a GPU; ``software`` draws cheaper on any renderer; ``full`` keeps viser's defaults."""

    def __post_init__(self) -> None:
        check_render_quality(self.render_quality)


PIXEL_RATIO_RANGE = (0.1, 4.0)
"""Allowed fixed canvas pixel ratios."""


def studio_url(host: str, port: int, pixel_ratio: float | None = None) -> str:
    """The studio's address; with ``pixel_ratio``, the viser client's fixed canvas pixel ratio in it.

    Raises:
        ToolawareError: a pixel ratio outside ``PIXEL_RATIO_RANGE`` or not finite.
    """
    base = f"http://{host}:{port}"
    if pixel_ratio is None:
        return base
    lo, hi = PIXEL_RATIO_RANGE
    if not (math.isfinite(pixel_ratio) and lo <= pixel_ratio <= hi):
        raise ToolawareError(f"pixel_ratio: got {pixel_ratio}; allowed: a number in [{lo:g}, {hi:g}] or none")
    return f"{base}/?fixedDpr={pixel_ratio:g}"


class Studio:
    """The running studio. ``close()`` stops the live loop, the jobs and the server."""

    def __init__(self, config: StudioConfig) -> None:
        studio_url(config.host, config.port, config.pixel_ratio)  # refuses a bad pixel ratio before any start
        self.config = config
        workcell = load_workcell(config.workcell)  # a bad file fails before anything is started
        # the folder the web client is served from (None: viser's stock one, without render quality)
        self.client_root = self._start_server(config)
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        self.editor = WorkcellEditor(workcell, path=config.workcell)
        self.live: Any = None
        self.train: Any = None
        self.api: Any = None
        self._closed = threading.Event()
        try:
            self._build(config)
        except BaseException:
            self.close()  # never leave a half-built server (or its threads) running
            raise

    def _start_server(self, config: StudioConfig) -> Path | None:
        """Start the viser server, serving the studio's copy of the web client (with the
        render-quality script) when it can be prepared and viser lets it; else viser's own."""
        root = prepare_client(config.render_quality)
        if root is None:
            self.server = self._viser_server(config)
            return None
        with serving_client_from(root) as swapped:
            self.server = self._viser_server(config)
        if not swapped or served_root(self.server) != root:
            log.warning(
                "render quality %r not applied: this viser (%s) no longer takes the studio's web client; "
                "serving viser's stock client",
                config.render_quality,
                getattr(viser, "__version__", "?"),
            )
            return None
        return root

    @staticmethod
    def _viser_server(config: StudioConfig) -> viser.ViserServer:
        return viser.ViserServer(host=config.host, port=config.port, label="Toolaware Studio", verbose=False)

    def _build(self, config: StudioConfig) -> None:
        self.scene = WorkcellScene(self.server)
        # shadows and the image-based lighting of the default environment map cost most of a frame on
        # software WebGL (headless browsers, remote desktops): the two default lights, no shadows
        self.server.scene.configure_default_lights(True, cast_shadow=False)
        self.server.scene.configure_environment_map(None)
        ws = self.editor.workcell.workspace.pose.xyz
        self.server.initial_camera.look_at = ws
        self.server.initial_camera.position = (ws[0] + 1.3, ws[1] - 1.2, ws[2] + 0.9)
        self.status = StatusBar(self.server.gui)
        tabs = self.server.gui.add_tab_group()
        self.configure = ConfigurePanel(
            self.server,
            tabs.add_tab("Configure", viser.Icon.TOOL),
            self.editor,
            self.scene,
            status=self.status,
        )
        if config.live:
            from app.studio.live_panel import LivePanel

            extra = dict(config.extra)
            if config.real is not None:
                from app.studio.real_source import real_sim_factory

                extra.setdefault("sim_factory", real_sim_factory(config.real))
                extra["real"] = config.real
                self.configure.lock_obstacles(
                    "A real robot is connected: scene obstacles are simulated only and do not apply "
                    "to the real cell (the camera sees its obstacles)."
                )
            self.live = LivePanel(
                self.server,
                tabs.add_tab("Live", viser.Icon.PLAYER_PLAY),
                self.editor,
                self.scene,
                render_hz=config.render_hz,
                geometry_hz=config.geometry_hz,
                scene_hz=config.scene_hz,
                status=self.status,
                **extra,
            )
            self.live.on_start = self._declutter
        if config.train:
            from app.studio.train_panel import TrainPanel

            self.train = TrainPanel(
                self.server,
                tabs.add_tab("Train", viser.Icon.SCHOOL),
                self.editor,
                runs_dir=config.runs_dir,
                on_use_model=self.live.use_model if self.live is not None else None,
            )
        if config.api_port is not None:
            from app.service.server import start_service_in_thread

            manager = self.train.manager if self.train is not None else None
            self.api = start_service_in_thread(
                config.host, config.api_port, jobs=manager, token=config.api_token
            )

    def _declutter(self) -> None:
        """When the live loop starts: hide the lattice, the edit gizmos and the floor grid (they cost
        most of a frame on software WebGL); the Configure checkboxes bring the first two back."""
        self.configure.lattice_cb.value = False  # type: ignore[misc]
        self.configure.gizmos_cb.value = False  # type: ignore[misc]
        self.scene.ground.visible = False

    @property
    def url(self) -> str:
        """Address to open in a browser (with the fixed pixel ratio when ``config.pixel_ratio`` is set)."""
        return studio_url(self.server.get_host(), self.server.get_port(), self.config.pixel_ratio)

    def wait(self, max_seconds: float | None = None) -> None:
        """Block the calling thread until :meth:`close` or ``max_seconds`` [s] (None: forever)."""
        deadline = None if max_seconds is None else time.monotonic() + max_seconds
        while not self._closed.is_set():
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return
            self._closed.wait(0.5 if left is None else min(0.5, left))

    def close(self) -> None:
        """Stop everything the studio started."""
        if self._closed.is_set():
            return
        self._closed.set()
        if self.live is not None:
            self.live.close()
        if self.api is not None:
            self.api.stop()
        if self.train is not None:
            self.train.close()
        self.server.stop()
