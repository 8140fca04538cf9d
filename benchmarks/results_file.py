"""A benchmark's results file: its figures with when and by what command they were measured."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def write_results(path: Path, result: dict, script: str, argv: list[str] | None) -> None:
    """Write ``result`` as JSON to ``path`` with ``measured_at`` (UTC) and ``command`` (``script``, a
    path under benchmarks/, with the arguments given: ``argv``, or the command line's if None)."""
    result = {**result, "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "command": " ".join([script, *(argv if argv is not None else sys.argv[1:])])}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {path}")
