"""``shakelab quench`` on the simulated bench: the CSV log, and SIGTERM leaving the bench safe."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from drivers.gamma_csv import read_gamma_csv

ROOT = Path(__file__).resolve().parents[1]


def quench_cmd(out, *extra):
    return [
        sys.executable,
        "-m",
        "server.cli",
        "quench",
        "--gamma0",
        "1.68",
        "--gamma-f",
        "3.36",
        "--bench",
        "sim",
        "--out",
        str(out),
        *extra,
    ]


def test_cli_writes_the_gamma_log(tmp_path):
    out = tmp_path / "q.csv"
    r = subprocess.run(
        quench_cmd(out, "--duration", "3", "--prep", "1", "--speed", "20"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "quench completed" in r.stdout
    lines = out.read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith("# shakelab bench Γ log")
    proto = json.loads(lines[1].removeprefix("# protocol: "))
    assert proto["segments"][1] == {"gamma": 3.36, "f_hz": 78.0, "duration_s": 3.0}
    ids = json.loads(lines[2].removeprefix("# identities: "))
    assert ids["relay"]["model"] == "CH340 USB relay module" and ids["accelerometer"]["odr_hz"] == 3200.0
    assert lines[3] == "t_s,gamma,sigma,flags"
    assert lines[-1] == "# status: completed"
    data = read_gamma_csv(out)
    assert data["protocol"] == proto and data["status"] == "completed"
    t, g = data["t_s"], data["gamma"]
    assert t.min() < -1 and t.max() > 2.8
    assert np.all(np.abs(g[t > 1.0] - 3.36) < 0.05)
    assert any("relay_switched t_s=0.00000" in x for x in lines)


def test_sigterm_aborts_safely_and_keeps_the_log(tmp_path):
    out = tmp_path / "q.csv"
    p = subprocess.Popen(
        quench_cmd(out, "--duration", "600", "--prep", "0.5", "--speed", "5"),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 90
        while time.time() < deadline:
            if out.exists() and "gamma_reached" in out.read_text(encoding="utf-8"):
                break
            time.sleep(0.2)
        else:
            raise AssertionError("the quench did not start in time")
        time.sleep(0.5)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
    assert p.returncode == 128 + signal.SIGTERM, err
    text = out.read_text(encoding="utf-8")
    assert text.rstrip().endswith("# status: aborted")
    safe = [x for x in text.splitlines() if x.startswith("# event: safe")]
    assert safe and '"problems": []' in safe[0]
    data = read_gamma_csv(out)
    assert data["status"] == "aborted"
    assert (data["t_s"] > 0).sum() >= 5 and (data["t_s"] < 0).sum() >= 5
