"""The bearer token that guards the control endpoints (start, abort, mark); reads stay open.

The token is ``SHAKELAB_TOKEN`` when set. Otherwise it is read from ``<data dir>/token``, and created
there (owner-only permissions) and printed once when that file does not exist yet.
"""

from __future__ import annotations

import os
import secrets
import sys
from pathlib import Path

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.settings import Settings

TOKEN_FILE = "token"


def resolve_token(settings: Settings, announce=None) -> str:
    """The control token for this service (see the module docstring)."""
    if settings.token:
        return settings.token
    path = Path(settings.data_dir) / TOKEN_FILE
    if path.exists():
        token = path.read_text().strip()
        if token:
            return token
    token = secrets.token_urlsafe(24)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(token + "\n")
    (announce or _print)(f"shakelab: generated the control token (stored in {path}): {token}")
    return token


def _print(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


_bearer = HTTPBearer(auto_error=False, description="the control token (SHAKELAB_TOKEN or <data dir>/token)")


def require_token(request: Request, credentials: HTTPAuthorizationCredentials | None = None) -> None:
    """FastAPI dependency: 401 without a bearer token, 403 with a wrong one."""
    if credentials is None:
        raise HTTPException(status_code=401, detail="this endpoint needs 'Authorization: Bearer <token>'",
                            headers={"WWW-Authenticate": "Bearer"})
    expected = request.app.state.token
    if not secrets.compare_digest(credentials.credentials.encode(), expected.encode()):
        raise HTTPException(status_code=403, detail="the bearer token is not this service's token")


def control(request: Request, credentials: HTTPAuthorizationCredentials | None = Depends(_bearer)) -> None:
    """Dependency for control endpoints (documents the bearer scheme in OpenAPI)."""
    require_token(request, credentials)
