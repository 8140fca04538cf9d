"""The package chooses numba's cache folder itself (twin.numba_cache): a ``shakelab twin`` started from
any folder loads the kernels the service, the tests or ``./dev`` compiled, and ``NUMBA_CACHE_DIR``
still wins when it is set. Each check runs in a subprocess: the folder is read when the twin is
imported, and this test process's own numba must keep its folder."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from twin.numba_cache import COMPILING_MESSAGE, ENTRY_KERNELS, default_cache_dir

ROOT = Path(__file__).resolve().parents[1]
WARM_CACHE = ROOT / ".cache" / "numba"
SHOW = ("import os, twin; from numba.core import config; "
        "print(os.environ.get('NUMBA_CACHE_DIR')); print(config.CACHE_DIR)")


def _env(**values) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME")}
    env.update(values)
    return env


def _python(code: str, env: dict, cwd: Path = ROOT) -> list[str]:
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=cwd, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.split("\n")


def test_default_folder_is_the_users_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "shakelab" / "numba"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_cache_dir() == tmp_path / "home" / ".cache" / "shakelab" / "numba"


def test_importing_the_twin_chooses_the_folder_without_numba_cache_dir(tmp_path):
    out = _python(SHOW, _env(XDG_CACHE_HOME=str(tmp_path)), cwd=tmp_path)
    want = str(tmp_path / "shakelab" / "numba")
    assert out[:2] == [want, want]


def test_numba_cache_dir_wins(tmp_path):
    mine = tmp_path / "mine"
    out = _python(SHOW, _env(XDG_CACHE_HOME=str(tmp_path / "xdg"), NUMBA_CACHE_DIR=str(mine)), cwd=tmp_path)
    assert out[:2] == [str(mine), str(mine)]


def test_numba_imported_first_still_gets_the_folder(tmp_path):
    out = _python("import numba; " + SHOW, _env(XDG_CACHE_HOME=str(tmp_path)), cwd=tmp_path)
    assert out[1] == str(tmp_path / "shakelab" / "numba")


def test_an_empty_folder_has_every_entry_kernel_to_compile(tmp_path):
    code = "from twin.numba_cache import uncompiled_kernels; print(','.join(uncompiled_kernels()))"
    out = _python(code, _env(NUMBA_CACHE_DIR=str(tmp_path / "empty")))
    want = [f"{m}.{n}" for m, names in ENTRY_KERNELS.items() for n in names]
    assert out[0].split(",") == want
    assert "first run only" in COMPILING_MESSAGE


@pytest.fixture(scope="module")
def warm_folder():
    """The repository's numba cache, warmed in a subprocess that uses it (cheap when already warm)."""
    code = "from server.runner import warm_twin_kernels; warm_twin_kernels()"
    done = subprocess.run([sys.executable, "-c", code], env=_env(NUMBA_CACHE_DIR=str(WARM_CACHE)), cwd=ROOT,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    return WARM_CACHE


def _cache_files(folder: Path) -> dict[str, float]:
    return {str(p): p.stat().st_mtime_ns for p in folder.rglob("*") if p.suffix in (".nbi", ".nbc")}


def test_shakelab_twin_from_another_folder_reuses_the_cache(warm_folder, tmp_path):
    # the user's cache folder (XDG_CACHE_HOME/shakelab/numba) is the warmed one; no NUMBA_CACHE_DIR
    xdg = tmp_path / "xdg"
    (xdg / "shakelab").mkdir(parents=True)
    (xdg / "shakelab" / "numba").symlink_to(warm_folder)
    before = _cache_files(warm_folder)
    work = tmp_path / "elsewhere"
    work.mkdir()
    shakelab = Path(sys.executable).with_name("shakelab")
    done = subprocess.run([str(shakelab), "twin", "--gamma-f", "3.5", "--duration", "0.01", "--lattice", "3",
                           "--threads", "1"], env=_env(XDG_CACHE_HOME=str(xdg)), cwd=work,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert COMPILING_MESSAGE not in done.stdout + done.stderr
    assert _cache_files(warm_folder) == before, "the run compiled and saved kernels again"


def test_shakelab_twin_says_when_it_compiles(tmp_path):
    shakelab = Path(sys.executable).with_name("shakelab")
    command = [str(shakelab), "twin", "--gamma-f", "3.5", "--duration", "0.01", "--lattice", "3",
               "--threads", "1"]
    proc = subprocess.Popen(command, env=_env(NUMBA_CACHE_DIR=str(tmp_path / "cold")), cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        first = proc.stdout.readline()  # said before anything compiles; the compilation is not waited for
    finally:
        proc.kill()
        proc.wait()
    assert COMPILING_MESSAGE in first
