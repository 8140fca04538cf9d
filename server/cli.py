"""The ``shakelab`` command line: one sub-command per job (serve, quench, twin, sweep, ...).

Each sub-command lives in its own module under ``server/commands/`` exposing
``register(subparsers)``; adding a command is adding a file to ``COMMANDS`` below.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from server import __version__

COMMANDS = ["serve", "quench", "sweep", "twin", "reference", "calibrate", "video"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="shakelab",
        description="Lab control and digital twin for vibrated monolayers of cubes.",
    )
    parser.add_argument("--version", action="version", version=f"shakelab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"server.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("server.commands"):
                continue  # a command whose module has not landed yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("shakelab: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
