"""What every route needs: the configuration, the job manager and the session manager."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from fastapi import Depends, Request

from app.service.config import ServiceConfig
from app.service.sessions import SessionManager
from toolaware_core.jobs.errors import JobParamError
from toolaware_core.jobs.manager import JobManager
from toolaware_core.jobs.paths import workcell_file
from toolaware_core.workcell import Workcell, load_workcell


@dataclass
class ServiceContext:
    """Shared state of one service instance (``app.state.ctx``)."""

    config: ServiceConfig
    jobs: JobManager
    sessions: SessionManager

    def workcell_path(self, name: str, must_exist: bool = True) -> Path:
        """The YAML file of workcell ``name`` (never outside the workcells root)."""
        p = workcell_file(Path(self.config.workcells_root), name, "name")
        if must_exist and not p.is_file():
            raise FileNotFoundError(name)
        return p

    def load_workcell(self, name: str) -> Workcell:
        """Load and validate workcell ``name`` (raises ``FileNotFoundError`` or ``WorkcellError``)."""
        return load_workcell(self.workcell_path(name))


def get_ctx(request: Request) -> ServiceContext:
    """FastAPI dependency returning the service context."""
    return request.app.state.ctx  # type: ignore[no-any-return]


Ctx = Annotated[ServiceContext, Depends(get_ctx)]
"""Route parameter type giving the service context."""

__all__ = ["Ctx", "JobParamError", "ServiceContext", "get_ctx"]
