"""Where numba keeps the twin's compiled kernels, and whether this machine has them yet.

The twin's kernels (:mod:`twin.kernels`, :mod:`twin.observables_kernels`) are compiled by numba on
their first call — about two minutes on a small machine — and kept on disk for the next process.
The package chooses that folder itself (:func:`choose_cache_dir`, run by ``twin/__init__``): the
service, its twin workers, a sweep's workers and ``shakelab twin`` started from any folder share one
compilation. ``NUMBA_CACHE_DIR``, when set, wins.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

COMPILING_MESSAGE = "compiling the twin's kernels (first run only)"
"""What a run shows while its worker compiles the kernels (run page, runs table, command line)."""

# The kernels the engine and the observables call from Python; compiling them compiles (and caches)
# every kernel they call. module → names
ENTRY_KERNELS = {
    "twin.kernels.integrate": ("advance", "forces", "poses"),
    "twin.kernels.neighbours": ("build_pairs", "pairs_of_cubes", "carry_history"),
    "twin.observables_kernels": ("pair_pass", "cube_orientation_order", "layer_geometry"),
}


def default_cache_dir() -> Path | None:
    """The per-user cache folder for numba's files: ``$XDG_CACHE_HOME/shakelab/numba``, else
    ``~/.cache/shakelab/numba``; None when there is no home folder to put it in."""
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = str(Path.home() / ".cache")
        except RuntimeError:  # no HOME and no password entry: numba's own default stays
            return None
    return Path(base) / "shakelab" / "numba"


def choose_cache_dir() -> str | None:
    """Set ``NUMBA_CACHE_DIR`` to :func:`default_cache_dir` unless it is set already; returns the
    folder in use (None: numba's default, ``__pycache__`` beside the sources). Must run before the
    kernels' modules are imported: numba reads the folder when a cached function is defined."""
    chosen = os.environ.get("NUMBA_CACHE_DIR")
    if not chosen:
        folder = default_cache_dir()
        if folder is None:
            return None
        chosen = os.environ["NUMBA_CACHE_DIR"] = str(folder)
    if "numba" in sys.modules:  # imported before the twin: its configuration read the environment then
        from numba.core import config

        config.CACHE_DIR = chosen
    return chosen


def uncompiled_kernels() -> list[str]:
    """The twin's entry kernels (``module.name``) that numba's cache holds no compiled code for, for
    their present source on this machine's CPU: the first run will compile them. Empty when all are
    cached. Reads numba's cache index only (no compilation)."""
    import importlib

    from numba.core.registry import cpu_target

    magic = cpu_target.target_context.codegen().magic_tuple()
    missing = []
    for module_name, names in ENTRY_KERNELS.items():
        module = importlib.import_module(module_name)
        for name in names:
            if not _cached(getattr(module, name), magic):
                missing.append(f"{module_name}.{name}")
    return missing


def _cached(dispatcher, magic) -> bool:
    """Whether the cache index of one numba dispatcher has an entry for its present bytecode and this
    CPU. Any failure to read it (another numba's layout) counts as not cached: the message then says
    compiling when it may only be loading, never the reverse."""
    try:
        index = dispatcher._cache._cache_file._load_index()  # {} when missing or the source changed
        func = dispatcher.py_func
        code = hashlib.sha256(func.__code__.co_code).hexdigest()
    except Exception:  # noqa: BLE001 - see the docstring
        return False
    if func.__closure__ is not None:  # the twin's kernels are module functions; a closure: unknown
        return False
    return any(key[1] == magic and key[2][0] == code for key in index)
