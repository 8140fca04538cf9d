"""``shakelab serve``: the service with the configured bench and twin, on the configured database."""

from __future__ import annotations

import argparse
import sys

from server.settings import SettingsError, load_settings


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the web service (REST API and dashboards)")
    p.add_argument("--host", help="bind address (overrides SHAKELAB_HOST)")
    p.add_argument("--port", help="TCP port (overrides SHAKELAB_PORT)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import os

    if args.host:
        os.environ["SHAKELAB_HOST"] = args.host
    if args.port:
        os.environ["SHAKELAB_PORT"] = str(args.port)
    try:
        settings = load_settings()
        settings.check_writable()
    except SettingsError as exc:
        print(f"shakelab: {exc}", file=sys.stderr)
        return 2

    import uvicorn

    from server.app import create_app

    app = create_app(settings)
    print(f"shakelab: serving on http://{settings.host}:{settings.port} (bench: {settings.bench}, "
          f"database: {settings.resolved_database_url})", flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="info")
    return 0
