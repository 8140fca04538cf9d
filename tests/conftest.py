"""Shared test set-up: numba's on-disk cache in the repo's ignored .cache/ so runs do not recompile,
and a loader for the scripts in tools/."""

import importlib.util
import os
from pathlib import Path

import pytest

os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".cache" / "numba"))
# starlette's TestClient sends "Host: testserver": the tests' service answers to that name as well
os.environ.setdefault("SHAKELAB_ALLOWED_HOSTS", "testserver")


@pytest.fixture(scope="session")
def tool_script():
    """Loads tools/<name>.py, a script run from the repository (not a package module)."""

    def load(name: str):
        path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
