"""The headless service: FastAPI endpoints over the job manager, workcells and live sessions.

``create_app(ServiceConfig(...))`` builds the ASGI app; ``start_service_in_thread(host, port)``
runs it with uvicorn in a background thread (the studio uses this) and returns a handle with
``stop()``. See docs/service.md.
"""

from app.service.config import ServiceConfig
from app.service.server import ServiceHandle, start_service_in_thread

__all__ = ["ServiceConfig", "ServiceHandle", "create_app", "start_service_in_thread"]


def create_app(config: ServiceConfig | None = None):  # type: ignore[no-untyped-def]
    """Build the FastAPI app (imported lazily so ``app.service`` stays light)."""
    from app.service.app import create_app as _create

    return _create(config)
