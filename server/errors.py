"""The error replies of the API, one shape each, as the OpenAPI declares them (server.openapi):

- every error: ``{"detail": "<one line saying what was wrong and what is allowed>"}``;
- 422 adds ``errors: [{field, message}]``, one entry per refused field (empty when what cannot be served
  is no one field's value, e.g. a fit the data cannot identify);
- 409 for a bench that is busy adds ``run_id``, the run that holds it.

:func:`declare_errors` makes the app's OpenAPI document say so (:func:`document_errors`).
"""

from __future__ import annotations

import re

from fastapi import Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

# "field: message", or "field=value: message" (the value possibly quoted, with colons inside)
_FIELD = re.compile(r"""^([a-z_][a-z0-9_.]*)(=(?:'[^']*'|"[^"]*"|[^\s:]*))?: (.+)$""", re.S)


NOT_FIELDS = frozenset({"allowed", "known", "expected", "got", "see"})
"""Words that begin the continuation of a message (``…; allowed: a, b``), not a field."""


def field_errors(detail: str) -> list[dict]:
    """``[{field, message}]`` of a detail written ``field: message[; field: message]`` (or
    ``field=value: message``, kept whole); a part that names no field (``allowed: …``) belongs to the one
    before. ``[]`` when the detail does not begin with a field."""
    errors: list[dict] = []
    for part in detail.split("; ") if isinstance(detail, str) else ():
        named = _FIELD.match(part)
        if named is not None and named.group(1) not in NOT_FIELDS:
            field, valued, message = named.groups()
            errors.append({"field": field, "message": part if valued else message})
        elif errors:
            errors[-1]["message"] += f"; {part}"
        else:
            return []
    return errors


async def http_error(request: Request, exc: StarletteHTTPException):
    """A raised HTTPException in the API's shape: a 422 gets its ``errors`` list."""
    if exc.status_code != 422:
        return await http_exception_handler(request, exc)
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    return JSONResponse(status_code=422, content={"detail": detail, "errors": field_errors(detail)},
                        headers=getattr(exc, "headers", None))


# -- the error shapes in the OpenAPI ---------------------------------------------------------------------

class FieldError(BaseModel):
    field: str = Field(description="the refused field (a parameter, a body field, or `body`)")
    message: str = Field(description="what is wrong with it and what is allowed")


class ErrorReply(BaseModel):
    detail: str = Field(description="one line: what was wrong and what is allowed")


class ValidationReply(ErrorReply):
    errors: list[FieldError] = Field(description="one entry per refused field; empty when what cannot be "
                                                 "served is no one field's value")


class BusyReply(ErrorReply):
    run_id: int = Field(description="the bench run that holds the bench")


# the statuses every operation, or every one that takes a body or a token, can answer
BAD_REQUEST = ("the `Host` header names no host of this service (SHAKELAB_ALLOWED_HOSTS), or "
               "`Content-Length` is not a number")
TOO_LARGE = "the request body is over 1 MB (1 000 000 bytes); it was not read"
NO_TOKEN = "no `Authorization: Bearer <token>` header"
WRONG_TOKEN = "the bearer token is not this service's"
REFUSED = "a parameter or the body is refused: `detail` in one line, `errors` field by field"
WITH_BODY = ("post", "put", "patch", "delete")


def _ref(model: type[BaseModel]) -> dict:
    return {"application/json": {"schema": {"$ref": f"#/components/schemas/{model.__name__}"}}}


def document_errors(schema: dict) -> dict:
    """Declare in an OpenAPI document the error replies this service sends (see the module): 422 as
    :class:`ValidationReply` (not FastAPI's list of ``{loc, msg, type}``), 400 on every operation, 413 on
    every one that may carry a body, 401 and 403 on those that need the token, and every other error
    status as :class:`ErrorReply` (a busy bench's 409 as :class:`BusyReply`)."""
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for model in (FieldError, ErrorReply, ValidationReply, BusyReply):
        found = model.model_json_schema(ref_template="#/components/schemas/{model}")
        components.update(found.pop("$defs", {}))
        components[model.__name__] = found
    for name in ("HTTPValidationError", "ValidationError"):
        components.pop(name, None)
    for ops in schema.get("paths", {}).values():
        for method, op in ops.items():
            responses = op.setdefault("responses", {})
            if "422" in responses:
                responses["422"] = {"description": REFUSED, "content": _ref(ValidationReply)}
            responses["400"] = {"description": BAD_REQUEST, "content": _ref(ErrorReply)}
            if method in WITH_BODY:
                responses["413"] = {"description": TOO_LARGE, "content": _ref(ErrorReply)}
            if op.get("security"):
                responses["401"] = {"description": NO_TOKEN, "content": _ref(ErrorReply)}
                responses["403"] = {"description": WRONG_TOKEN, "content": _ref(ErrorReply)}
            for status, response in responses.items():
                if status.isdigit() and int(status) >= 400 and "content" not in response:
                    response["content"] = _ref(ErrorReply)
            op["responses"] = dict(sorted(responses.items()))
    return schema


def declare_errors(app) -> None:
    """``app.openapi()`` (and /openapi.json, /docs) with the error replies declared."""
    generate = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            app.openapi_schema = document_errors(generate())
        return app.openapi_schema

    app.openapi = openapi
