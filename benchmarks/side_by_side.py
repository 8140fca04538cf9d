"""Running the twin's engine of another source tree (a git worktree of the commit before a change) beside
this tree's, for benchmarks that compare the two in one run.

Each engine runs in its own process with ``PYTHONPATH`` on its tree and its own numba cache
(``<tree>/.cache/numba``: two versions of the kernels must never share a cache folder). A worker is
Python source run with ``python -c``; it prints one JSON object as its last line of output.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def tree_env(tree: Path) -> dict[str, str]:
    """The environment of a process that imports the engine of ``tree``."""
    tree = Path(tree).resolve()
    return dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(tree / ".cache" / "numba"))


def run_worker(tree: Path, source: str, args: list, timeout_s: float | None = None) -> dict:
    """Run ``source`` with ``args`` (stringified) against the engine of ``tree``; its last line of
    output, parsed as JSON. A failing worker raises with its error output."""
    tree = Path(tree).resolve()
    if not (tree / "twin" / "engine.py").is_file():
        raise FileNotFoundError(f"{tree}: not a shakelab source tree (no twin/engine.py)")
    out = subprocess.run([sys.executable, "-c", source, *map(str, args)], env=tree_env(tree), cwd=tree,
                         capture_output=True, text=True, timeout=timeout_s)
    if out.returncode != 0:
        raise RuntimeError(f"worker in {tree} failed (exit {out.returncode}):\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])
