"""Shared test set-up: numba's on-disk cache in the repo's ignored .cache/ so runs do not recompile,
a loader for the scripts in tools/, and the headless browser of the page tests."""

import importlib.util
import os
import shutil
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


CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


@pytest.fixture(scope="module")
def browser():
    """Debian's headless Chromium through Playwright, one per test module (skips without it). Not one
    per session: Playwright's sync API keeps an event loop running while it is open, and the tests
    after it that call asyncio.run() would fail."""
    if not (os.path.exists(CHROMIUM) or shutil.which("chromium")):
        pytest.skip(f"{CHROMIUM} is missing: ./dev test installs Debian's chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, request):
    """A fresh browser tab; any uncaught script error in it fails the test. Its viewport and its default
    wait are the test module's PAGE_VIEWPORT and PAGE_TIMEOUT_MS (1400 × 1000 px and 20 s unless set)."""
    viewport = getattr(request.module, "PAGE_VIEWPORT", {"width": 1400, "height": 1000})
    context = browser.new_context(viewport=viewport)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.set_default_timeout(getattr(request.module, "PAGE_TIMEOUT_MS", 20_000))
    yield pg
    context.close()
    assert not errors, f"script errors in the page: {errors}"
