"""The run store and the service on PostgreSQL (SHAKELAB_DATABASE_URL=postgresql+psycopg://…), against
a throw-away server started here with the machine's own PostgreSQL binaries: the Alembic schema, a
twin run through the service (series, frames, g(r), events), the batched writer's 10⁵ samples read
back exactly, and runs a crash left active marked interrupted at the next start. Skipped where
there is no PostgreSQL server binary (initdb) or no psycopg."""

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings

psycopg = pytest.importorskip("psycopg")


def _pg_bin(name: str) -> str | None:
    found = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return found[-1] if found else shutil.which(name)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(cmd: list[str]) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}): {done.stdout}{done.stderr}")


@pytest.fixture(scope="module")
def pg_url():
    initdb, pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
    if not (initdb and pg_ctl):
        pytest.skip("no PostgreSQL server binaries (initdb, pg_ctl) on this machine")
    as_user: list[str] = []
    # not under pytest's root-only temporary folder: the server's user must reach its data
    root = Path(tempfile.mkdtemp(prefix="shakelab-pg-"))
    if os.geteuid() == 0:  # initdb refuses to run as root: run the server as the postgres user
        try:
            pw = pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no postgres user for the server")
        as_user = ["runuser", "-u", "postgres", "--"]
        os.chown(root, pw.pw_uid, pw.pw_gid)
    data, port = root / "data", _free_port()
    try:
        _run([*as_user, initdb, "-D", str(data), "-A", "trust", "-U", "postgres"])
        _run([*as_user, pg_ctl, "-D", str(data), "-l", str(root / "log"), "-w",
              "-o", f"-p {port} -k {root} -c listen_addresses=''", "start"])
        with psycopg.connect(host=str(root), port=port, user="postgres", dbname="postgres",
                             autocommit=True) as conn:
            conn.execute("CREATE DATABASE shakelab")
        yield f"postgresql+psycopg://postgres@/shakelab?host={root}&port={port}"
    finally:
        subprocess.run([*as_user, pg_ctl, "-D", str(data), "-m", "immediate", "stop"], capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


def _twin_row(**over):
    row = dict(kind="twin", role="twin", status="running", gamma0=1.68, gamma_f=3.5, f0_hz=125.0,
               f_hz=60.0, prep_s=0.0, duration=5.0, lattice=4, model="spherocube", preset="standard",
               seed=0, protocol={"segments": []})
    row.update(over)
    return row


def test_a_twin_run_through_the_service_is_stored_and_served(tmp_path, pg_url):
    settings = Settings(data_dir=tmp_path, token="pg-token", database_url=pg_url)
    with TestClient(create_app(settings)) as client:
        assert client.get("/api/health").json()["database"] is True
        reply = client.post("/api/runs", json={"kind": "twin", "gamma_f": 3.5, "duration": 0.5, "lattice": 2},
                            headers={"Authorization": "Bearer pg-token"})
        assert reply.status_code == 201, reply.text
        run_id = reply.json()["id"]
        deadline = time.monotonic() + 420  # a cold numba cache compiles the kernels first
        while (run := client.get(f"/api/runs/{run_id}").json())["status"] in ("queued", "running"):
            assert time.monotonic() < deadline, "the twin run did not end"
            time.sleep(0.2)
        assert run["status"] == "completed", run["error"]
        phi = client.get(f"/api/runs/{run_id}/series/phi_s").json()
        frames = client.get(f"/api/runs/{run_id}/frames").json()["items"]
        assert len(phi["t"]) == len(frames) >= 10  # one Φ_s sample per frame
        assert client.get(f"/api/runs/{run_id}/frames/{frames[-1]['k']}").status_code == 200
        assert client.get(f"/api/runs/{run_id}/rdf").json()["items"]
        assert "preset" in [e["kind"] for e in client.get(f"/api/runs/{run_id}/events").json()["items"]]


def test_samples_round_trip_and_a_restart_marks_active_runs_interrupted(tmp_path, pg_url):
    settings = Settings(data_dir=tmp_path, token="pg-token", database_url=pg_url, flush_interval_s=0.1)
    app = create_app(settings)
    store = app.state.store
    running, done = store.create_runs([_twin_row(), _twin_row(status="completed")])
    t = np.arange(100_000) * 1e-4
    v = np.sin(t)
    for lo in range(0, t.size, 1000):
        store.append_samples(running.id, "gamma", t[lo:lo + 1000], v[lo:lo + 1000])
    store.close()  # flushes, then the process "dies": nothing marks the run over

    with TestClient(create_app(settings)) as client:
        by_id = {r["id"]: r for r in client.get("/api/runs?limit=200").json()["items"]}
        assert by_id[running.id]["status"] == "interrupted"
        assert by_id[done.id]["status"] == "completed"
        back = client.get(f"/api/runs/{running.id}/series/gamma").json()
        assert np.array_equal(back["t"], t) and np.array_equal(back["v"], v)
