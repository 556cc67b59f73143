"""Configuration of the service, and the rule that non-loopback binds need a token."""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass, field
from pathlib import Path

from toolaware_core.errors import ToolawareError
from toolaware_core.workcell.summary import REPO_ROOT, WORKCELLS_DIR

TOKEN_ENV = "TOOLAWARE_TOKEN"
"""Environment variable read for the bearer token when none is given."""


class ServiceConfigError(ToolawareError, ValueError):
    """The service cannot start with these settings (names the setting and what is allowed)."""


def is_loopback(host: str) -> bool:
    """True for ``localhost``, 127.0.0.0/8 and ::1."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ServiceConfig:
    """Everything the service needs; all paths may point at temporary directories in tests."""

    host: str = "127.0.0.1"
    """Address to bind. Anything but loopback requires ``token``."""
    port: int = 8090
    """TCP port (0: any free port, see the handle's ``port``)."""
    token: str | None = None
    """Bearer token required for mutating endpoints and streams (None: none, loopback only)."""
    runs_root: Path = field(default_factory=lambda: REPO_ROOT / "runs")
    """Job records (``jobs.sqlite``), logs and artifacts."""
    workcells_root: Path = WORKCELLS_DIR
    """Workcell YAML files served and edited by the API."""
    max_concurrent_jobs: int = 1
    """K: jobs running at once (the rest are queued)."""
    max_sessions: int = 8
    """Live sessions at once."""
    max_request_bytes: int = 1 << 20
    """Largest accepted request body (and WebSocket message) [bytes]."""
    max_queued_jobs: int = 100
    """Jobs waiting at once; more submissions are refused (429) until the queue drains."""
    protect_reads: bool = False
    """Require the token for reads too (job logs, artifacts, workcells), not only for changes and streams."""
    job_poll_s: float = 0.1
    """Job monitor period [s]."""
    allow_real_robot: bool = False
    """Accept real-robot sessions (``driver: real``: an arm that moves); requires ``token``, even on
    loopback, so only token holders can start, command or keep alive a real session."""

    def __post_init__(self) -> None:
        if not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ServiceConfigError(f"port: got {self.port!r}; allowed: an integer in [0, 65535]")
        if self.token is not None and len(self.token) < 8:
            raise ServiceConfigError("token: got a string shorter than 8 characters; allowed: 8 or more")
        if not is_loopback(self.host) and not self.token:
            raise ServiceConfigError(
                f"host: got {self.host!r} without a token; allowed: a loopback address (127.0.0.1, ::1,"
                f" localhost), or set --token / ${TOKEN_ENV} to bind to other addresses"
            )
        if not 1 <= self.max_concurrent_jobs <= 64:
            raise ServiceConfigError(
                f"max_concurrent_jobs: got {self.max_concurrent_jobs!r}; allowed: an integer in [1, 64]"
            )
        if not 0 <= self.max_sessions <= 256:
            raise ServiceConfigError(
                f"max_sessions: got {self.max_sessions!r}; allowed: an integer in [0, 256]"
            )
        if not 1 <= self.max_queued_jobs <= 100_000:
            raise ServiceConfigError(
                f"max_queued_jobs: got {self.max_queued_jobs!r}; allowed: an integer in [1, 100000]"
            )
        if self.allow_real_robot and not self.token:
            raise ServiceConfigError(
                "allow_real_robot: got True without a token; allowed: set --token / $TOOLAWARE_TOKEN as"
                " well (real-robot sessions always need the token, even on loopback)"
            )
        if self.protect_reads and not self.token:
            raise ServiceConfigError("protect_reads: got True without a token; allowed: set a token as well")
        if not 1024 <= self.max_request_bytes <= 1 << 28:
            raise ServiceConfigError(
                f"max_request_bytes: got {self.max_request_bytes!r}; allowed: an integer in [1024, 268435456]"
            )


def token_from_env(given: str | None) -> str | None:
    """``given`` if set, else ``$TOOLAWARE_TOKEN`` if set, else None."""
    return given or os.environ.get(TOKEN_ENV) or None
