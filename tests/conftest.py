"""Shared test set-up: numba's on-disk cache in the repo's ignored .cache/ so runs do not recompile."""

import os
from pathlib import Path

os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".cache" / "numba"))
