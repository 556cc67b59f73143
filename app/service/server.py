"""Run the service with uvicorn: in the foreground (``toolaware serve``) or in a background thread."""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, replace
from typing import Any

import uvicorn

from app.service.config import ServiceConfig
from app.service.sessions import SessionBackend
from toolaware_core.jobs.manager import JobManager


@dataclass
class ServiceHandle:
    """A service running in a background thread."""

    server: uvicorn.Server
    thread: threading.Thread
    host: str
    port: int
    """The bound port (the actual one when 0 was asked for)."""

    @property
    def url(self) -> str:
        """Base URL, e.g. ``http://127.0.0.1:8090``."""
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{h}:{self.port}"

    def stop(self, timeout: float = 15.0) -> None:
        """Stop serving (sessions stopped, running jobs terminated and marked interrupted)."""
        self.server.should_exit = True
        self.thread.join(timeout=timeout)


def _free_port(host: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def make_server(
    config: ServiceConfig,
    session_backend: SessionBackend | None = None,
    jobs: JobManager | None = None,
    **uvicorn_kw: Any,
) -> uvicorn.Server:
    """A uvicorn server for the app (not started); ``jobs``: a started job manager to share."""
    from app.service.app import create_app

    app = create_app(config, session_backend, jobs=jobs)
    kw: dict[str, Any] = {
        "log_level": "warning",
        "ws": "websockets-sansio",
        "lifespan": "on",
        "ws_max_size": config.max_request_bytes,
    }
    kw.update(uvicorn_kw)
    return uvicorn.Server(uvicorn.Config(app, host=config.host, port=config.port, **kw))


def start_service_in_thread(
    host: str = "127.0.0.1",
    port: int = 0,
    config: ServiceConfig | None = None,
    session_backend: SessionBackend | None = None,
    jobs: JobManager | None = None,
    startup_timeout: float = 30.0,
    **config_kw: Any,
) -> ServiceHandle:
    """Start the service in a daemon thread and wait until it accepts connections.

    Args:
        host, port: where to bind (port 0: a free port, see ``handle.port``).
        config: a full configuration (``host``/``port`` override its fields); or pass
            ``ServiceConfig`` fields as keywords (``token=``, ``runs_root=``, ...).
        session_backend: where live loops come from (default: MuJoCo when available).
        jobs: a started :class:`~toolaware_core.jobs.manager.JobManager` to share (the studio's own),
            so the studio and the API see the same jobs; it keeps running after ``stop()``.
        startup_timeout: seconds to wait for the server to come up.

    Returns:
        A :class:`ServiceHandle`; call ``stop()`` to end it.
    """
    if port == 0:
        port = _free_port(host)
    cfg = replace(config or ServiceConfig(**config_kw), host=host, port=port)
    server = make_server(cfg, session_backend, jobs)
    server.config.install_signal_handlers = False  # type: ignore[attr-defined]
    t = threading.Thread(target=server.run, name="toolaware-service", daemon=True)
    t.start()
    deadline = time.monotonic() + startup_timeout
    while not server.started:
        if not t.is_alive():
            raise RuntimeError(f"the service failed to start on {host}:{port} (see the log above)")
        if time.monotonic() > deadline:
            server.should_exit = True
            raise RuntimeError(f"the service did not start on {host}:{port} within {startup_timeout} s")
        time.sleep(0.02)
    return ServiceHandle(server=server, thread=t, host=host, port=port)
