"""The FastAPI application: routes grouped by resource, the dashboard pages from ``web/``.

At start-up the store's schema is migrated to the newest revision (Alembic) and runs a crash left
active are marked ``interrupted`` (ended when their data last came, censored at the time they covered);
before the first request the bench is opened and made safe when one of them drove it. The control token
is resolved (see :mod:`server.auth`).
"""

from __future__ import annotations

import logging
import re
import threading
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from sqlalchemy import text
from starlette.datastructures import MutableHeaders
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server import __version__
from server.auth import resolve_token
from server.database import make_engine, mark_interrupted, migrate
from server.errors import declare_errors, http_error
from server.guards import MAX_BODY_BYTES, BodyLimit, HostCheck, allowed_host_names, brief
from server.routes import bench, calibrate, data, fits, reference, runs, stream, sweeps, video
from server.settings import Settings, get_settings
from server.store import Store
from web import WEB_DIR

log = logging.getLogger("shakelab.app")


def explain_validation(exc: RequestValidationError) -> tuple[str, list[dict]]:
    """One readable line naming each refused field and what it allows, plus the same per field."""
    errors = []
    for err in exc.errors():
        loc = [str(x) for x in err.get("loc", ()) if x not in ("body", "query", "path", "header")]
        field = ".".join(loc) or "body"
        msg = err.get("msg", "invalid").removeprefix("Value error, ")
        named = re.match(r"^([a-z_0-9]+): (.*)$", msg, re.S)
        if field == "body" and named:
            field, msg = named.groups()
        ctx = err.get("ctx") or {}
        if err.get("type") == "json_invalid":
            # FastAPI's loc is ("body", <character position>): say what is wrong and where
            position = err["loc"][-1] if err.get("loc") else None
            field, named = "body", None
            msg = f"is not valid JSON: {ctx.get('error', 'cannot be decoded')}"
            if isinstance(position, int):
                msg += f" at character {position}"
        elif err.get("type") == "extra_forbidden":
            msg = "is not a field of this request"
        elif err.get("type") == "literal_error" and "expected" in ctx:
            msg = f"must be one of {ctx['expected']}"
        got = err.get("input") if not named else None
        # a refused value is repeated only in brief: a 1 MB string is not sent back (twice)
        shown = "" if isinstance(got, dict | list) or got is None else f" (got {brief(got)})"
        errors.append({"field": field, "message": f"{msg}{shown}"})
    return "; ".join(f"{e['field']}: {e['message']}" for e in errors), errors


def _held_by_sweeps(store: Store, data_dir, run_ids: list[int]) -> set[int]:
    from server.sweep import runs_held

    held = runs_held(store, data_dir, run_ids)
    if held:
        log.warning("runs %s are being run by a sweep process now: left as they are", sorted(held))
    return held


class PagePolicy:
    """A Content-Security-Policy header on the replies to ``paths``. Plain ASGI: an ``@app.middleware``
    function would pass every reply, each live stream's messages among them, through a memory stream
    and a task of its own."""

    def __init__(self, app: ASGIApp, paths: set[str], policy: str):
        self.app, self.paths, self.policy = app, paths, policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] not in self.paths:
            await self.app(scope, receive, send)
            return

        async def with_policy(message: Message) -> None:
            if message["type"] == "http.response.start":
                MutableHeaders(scope=message)["Content-Security-Policy"] = self.policy
            await send(message)

        await self.app(scope, receive, with_policy)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    engine = make_engine(settings.resolved_database_url)
    store = Store(engine, flush_interval_s=settings.flush_interval_s, sample_trace=settings.sample_trace)
    db_error = None
    interrupted: list[int] = []
    try:
        migrate(engine)
        interrupted = mark_interrupted(
            engine, lambda ids: _held_by_sweeps(store, settings.data_dir, ids))
        if interrupted:
            log.warning("runs %s were active when the service stopped: marked interrupted", interrupted)
    except Exception as exc:  # noqa: BLE001 - the service starts and reports the database as down
        db_error = f"{type(exc).__name__}: {exc}"
        log.error("the run store cannot be used: %s", db_error)
    store.start()

    from server.runner import RunManager

    runner = RunManager(store, settings)

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        # before any request: a bench a crash left driven is switched off before a run can start
        runner.safe_after_restart(interrupted)
        yield
        runner.shutdown()
        store.close()

    # /docs and /redoc from Swagger UI's and ReDoc's files shipped in fastapi-offline: a lab without
    # internet still reads its API (FastAPI's own pages load them from a CDN)
    app = FastAPIOffline(title="shakelab", version=__version__, lifespan=lifespan,
                         description="Vibrated cube monolayers: bench + twin. Contract: docs/api.md",
                         # no validator badge: it would send the schema to validator.swagger.io
                         swagger_ui_parameters={"validatorUrl": None})
    # ReDoc's bundle draws its sidebar logo from cdn.redoc.ly whatever its options: the API pages tell
    # the browser to load from this service only, so nothing leaves the lab (the logo is then left out)
    app.add_middleware(PagePolicy, paths={"/docs", "/redoc"}, policy=(
        "default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
        "img-src 'self' data:; worker-src 'self' blob:; font-src 'self' data:"))

    app.state.settings = settings
    # set when the server begins to stop (server.commands.serve): live streams end on it, since
    # the server waits for open responses before it shuts the application down
    app.state.stopping = threading.Event()
    app.state.engine = engine
    app.state.store = store
    app.state.runner = runner
    app.state.db_error = db_error
    app.state.token = resolve_token(settings)

    app.add_exception_handler(StarletteHTTPException, http_error)
    declare_errors(app)  # the OpenAPI says what these handlers and the guards reply

    @app.exception_handler(RequestValidationError)
    async def _validation(_request: Request, exc: RequestValidationError) -> JSONResponse:
        detail, errors = explain_validation(exc)
        return JSONResponse(status_code=422, content={"detail": detail, "errors": errors})

    @app.get("/api/health")
    def health() -> dict:
        try:
            with engine.connect() as conn:
                conn.execute(text("SELECT 1"))
            db_ok = app.state.db_error is None
        except Exception:  # noqa: BLE001 - the health check reports, it does not raise
            db_ok = False
        write_error = store.last_write_error
        return {"status": "ok" if db_ok and write_error is None else "degraded", "version": __version__,
                "database": db_ok, "bench": settings.bench,
                "database_error": app.state.db_error, "last_write_error": write_error}

    for module in (runs, data, stream, fits, bench, sweeps, reference, calibrate, video):
        app.include_router(module.router)

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(WEB_DIR / "index.html")

    app.mount("/web", StaticFiles(directory=WEB_DIR), name="web")
    # outside everything else: a body over the limit is refused before it is read or a token checked
    app.add_middleware(BodyLimit, limit=MAX_BODY_BYTES)
    # outermost: a request to a host name the service does not have (DNS rebinding) is served nothing
    app.add_middleware(HostCheck, names=allowed_host_names(settings.host, settings.allowed_host_names))
    return app
