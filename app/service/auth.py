"""Bearer-token access control for mutating endpoints and streams."""

from __future__ import annotations

import hmac

from fastapi import HTTPException, Request, WebSocket, status
from starlette.requests import HTTPConnection


def _ok(given: str | None, token: str) -> bool:
    return given is not None and hmac.compare_digest(given.encode(), token.encode())


def _bearer(header: str | None) -> str | None:
    if header and header[:7].lower() == "bearer ":
        return header[7:].strip()
    return None


def require_token(request: Request) -> None:
    """FastAPI dependency: 401 unless the configured token is sent as ``Authorization: Bearer``."""
    token = request.app.state.ctx.config.token
    if token is None:
        return
    if not _ok(_bearer(request.headers.get("authorization")), token):
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="missing or wrong bearer token (send 'Authorization: Bearer <token>')",
            headers={"WWW-Authenticate": "Bearer"},
        )


def require_token_for_reads(conn: HTTPConnection) -> None:
    """App-wide dependency: with ``protect_reads``, every HTTP request needs the token (streams check
    it themselves, see :func:`websocket_allowed`)."""
    if conn.scope["type"] == "http" and conn.app.state.ctx.config.protect_reads:
        token = conn.app.state.ctx.config.token
        if not _ok(_bearer(conn.headers.get("authorization")), token):
            raise HTTPException(
                status_code=status.HTTP_401_UNAUTHORIZED,
                detail="missing or wrong bearer token (send 'Authorization: Bearer <token>')",
                headers={"WWW-Authenticate": "Bearer"},
            )


def authenticated(conn: HTTPConnection) -> bool:
    """True when no token is configured or the request carries it (bearer header; streams: or ``?token=``).

    Used for the dead-man heartbeat of real sessions: a read without the token never keeps a robot alive.
    """
    token = conn.app.state.ctx.config.token
    if token is None:
        return True
    if _ok(_bearer(conn.headers.get("authorization")), token):
        return True
    return conn.scope["type"] == "websocket" and _ok(conn.query_params.get("token"), token)


def websocket_allowed(ws: WebSocket) -> bool:
    """True when no token is configured, or it came as a bearer header or ``?token=``."""
    token = ws.app.state.ctx.config.token
    if token is None:
        return True
    return _ok(_bearer(ws.headers.get("authorization")), token) or _ok(ws.query_params.get("token"), token)
