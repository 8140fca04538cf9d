"""examples/scripted_sweep.py against a live service (uvicorn on a free port) with the real twin: it
starts the sweep, waits for every run, and reports the fit — here the service's refusal, since 0.1 s
runs on a 3 × 3 scene cannot melt, which the script must relay with its reason (exit status 3)."""

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import uvicorn

from server.app import create_app
from server.settings import Settings

pytest.importorskip("twin.engine")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", autouse=True)
def warm_twin():
    """Compile the twin's kernels here first (slow only on a cold numba cache), so the workers the
    service starts load them from the cache and the waits below measure the service, not numba."""
    from server.runner import warm_twin_kernels

    warm_twin_kernels()


def test_scripted_sweep_runs_the_quenches_and_relays_the_fit_outcome(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, max_twin_workers=2))  # token generated into the data dir
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 10
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.02)
        env = dict(os.environ, SHAKELAB_TOKEN="")
        proc = subprocess.run(
            [sys.executable, "examples/scripted_sweep.py", "--url", f"http://127.0.0.1:{port}",
             "--data-dir", str(tmp_path), "--gamma-f", "3.5", "4.0", "--realizations", "1",
             "--duration", "0.1", "--lattice", "3", "--poll", "0.2"],
            cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    finally:
        server.should_exit = True
        thread.join(timeout=20)
    out = proc.stdout
    assert proc.returncode == 3, out + proc.stderr
    assert "started 2 twin runs" in out
    assert out.count("completed, not melted by") == 2
    assert "no fit:" in out
    runs, total = app.state.store.list_runs(kind="twin")
    assert total == 2 and {r.gamma_f for r in runs} == {3.5, 4.0}
