"""The error replies of the API, one shape each, as the OpenAPI declares them (server.openapi):

- every error: ``{"detail": "<one line saying what was wrong and what is allowed>"}``;
- 422 adds ``errors: [{field, message}]``, one entry per refused field (empty when what cannot be served
  is no one field's value, e.g. a fit the data cannot identify);
- 409 for a bench that is busy adds ``run_id``, the run that holds it.
"""

from __future__ import annotations

import re

from fastapi import Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

_FIELD = re.compile(r"^([a-z_][a-z0-9_.]*): (.+)$", re.S)


def field_errors(detail: str) -> list[dict]:
    """``[{field, message}]`` of a detail written ``field: message[; field: message]``, else ``[]``."""
    errors = []
    for part in detail.split("; ") if isinstance(detail, str) else ():
        named = _FIELD.match(part)
        if named is None:
            return []
        errors.append({"field": named.group(1), "message": named.group(2)})
    return errors


async def http_error(request: Request, exc: StarletteHTTPException):
    """A raised HTTPException in the API's shape: a 422 gets its ``errors`` list."""
    if exc.status_code != 422:
        return await http_exception_handler(request, exc)
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    return JSONResponse(status_code=422, content={"detail": detail, "errors": field_errors(detail)},
                        headers=getattr(exc, "headers", None))
