"""The headless service: FastAPI endpoints over the job manager, workcells and live sessions.

``create_app(ServiceConfig(...))`` builds the ASGI app; ``start_service_in_thread(host, port)``
runs it with uvicorn in a background thread (the studio uses this) and returns a handle with
``stop()``. See docs/service.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from app.service.config import ServiceConfig

if TYPE_CHECKING:
    from app.service.server import ServiceHandle

__all__ = ["ServiceConfig", "ServiceHandle", "create_app", "start_service_in_thread"]


def __getattr__(name: str) -> Any:
    """``ServiceHandle`` and ``start_service_in_thread`` load uvicorn: imported on first use, so that
    building the CLI parser (which reads ``ServiceConfig``) works where uvicorn is not installed."""
    if name in ("ServiceHandle", "start_service_in_thread"):
        from app.service import server

        return getattr(server, name)
    raise AttributeError(f"module 'app.service' has no attribute {name!r}")


def create_app(config: ServiceConfig | None = None):  # type: ignore[no-untyped-def]
    """Build the FastAPI app (imported lazily so ``app.service`` stays light)."""
    from app.service.app import create_app as _create

    return _create(config)
