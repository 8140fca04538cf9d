"""``shakelab serve``: the service with the configured bench and twin, on the configured database."""

from __future__ import annotations

import argparse
import sys

from server.settings import SettingsError, load_settings

GRACEFUL_SHUTDOWN_S = 2
"""Seconds a stop waits for open requests (live streams among them) before it cancels them."""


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
          f"database: {settings.database_url_shown})", flush=True)
    class Server(uvicorn.Server):
        def handle_exit(self, sig, frame):
            # Live streams never end by themselves, and the server waits for open responses before
            # it stops the application (ending the runs, leaving the bench safe): tell them to end.
            app.state.stopping.set()
            super().handle_exit(sig, frame)

    # the limit is the backstop for any other request that does not finish: it is then cancelled
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level="info",
                            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
    Server(config).run()
    return 0
