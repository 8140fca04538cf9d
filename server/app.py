"""The FastAPI application: routes grouped by resource, the dashboard pages from ``web/``."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy import create_engine, text

from server import __version__
from server.settings import Settings, get_settings
from web import WEB_DIR


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    app = FastAPI(title="shakelab", version=__version__, description="Vibrated cube monolayers: bench + twin")
    app.state.settings = settings
    engine = create_engine(settings.resolved_database_url)
    app.state.engine = engine

    @app.get("/api/health")
    def health() -> dict:
        try:
            with engine.connect() as conn:
                conn.execute(text("SELECT 1"))
            db_ok = True
        except Exception:  # noqa: BLE001 - the health check reports, it does not raise
            db_ok = False
        return {"status": "ok" if db_ok else "degraded", "version": __version__,
                "database": db_ok, "bench": settings.bench}

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(WEB_DIR / "index.html")

    app.mount("/web", StaticFiles(directory=WEB_DIR), name="web")
    return app
