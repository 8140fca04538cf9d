"""REST replies a newcomer meets: every problem of a bench request at once (as a twin request's),
a series name the service does not know is a 404 naming the known ones, and waiting for a run's end
with one long-poll (GET /api/runs/{id}/wait) instead of a polling loop."""

from __future__ import annotations

import threading
import time

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings

TOKEN = "requests-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def client(tmp_path):
    settings = Settings(data_dir=tmp_path, token=TOKEN, flush_interval_s=0.05)
    with TestClient(create_app(settings), base_url="http://localhost") as c:
        yield c


def _row(**over):
    row = dict(kind="twin", role="twin", status="completed", gamma0=1.68, gamma_f=3.5, f0_hz=125.0, f_hz=60.0,
               prep_s=0.0, duration=5.0, lattice=4, model="spherocube", preset="standard", seed=0,
               protocol={"segments": []})
    row.update(over)
    return row


def _fields(reply) -> list[str]:
    assert reply.status_code == 422, reply.text
    return [e["field"] for e in reply.json()["errors"]]


@pytest.mark.parametrize("kind", ["bench", "paired"])
def test_a_bench_request_reports_every_problem_at_once(client, kind):
    body = {"kind": kind, "gamma_f": 7, "gamma0": 0, "prep_s": 0}
    reply = client.post("/api/runs", json=body, headers=AUTH)
    assert _fields(reply) == ["prep_s", "gamma0", "gamma_f"]
    detail = reply.json()["detail"]
    assert "prep_s: must be > 0" in detail and "gamma0: must be > 0" in detail and "safety ceiling" in detail
    # the fields' own checks and the bench's together
    body = {"kind": kind, "gamma_f": 13, "prep_s": 0, "lattice": 1}
    reply = client.post("/api/runs", json=body, headers=AUTH)
    assert sorted(_fields(reply)) == ["gamma_f", "lattice", "prep_s"]
    assert client.get("/api/runs").json()["total"] == 0  # nothing half-created


def test_a_twin_request_keeps_its_twin_limits(client):
    reply = client.post("/api/runs", json={"kind": "twin", "gamma_f": 13, "lattice": 1}, headers=AUTH)
    assert sorted(_fields(reply)) == ["gamma_f", "lattice"]
    body = {"kind": "twin", "gamma_f": 8, "prep_s": 0, "gamma0": 0, "duration": 0.01, "lattice": 2}
    ok = client.post("/api/runs", json=body, headers=AUTH)
    assert ok.status_code == 201, ok.text  # Γ above the bench's ceiling and no preparation: fine for a twin
    client.post(f"/api/runs/{ok.json()['id']}/abort", headers=AUTH)


def test_an_unknown_series_is_404_naming_the_known_ones(client):
    store = client.app.state.store
    (run,) = store.create_runs([_row()])
    store.append_samples(run.id, "phi_s", [0.0], [1.0])
    store.append_samples(run.id, "probe_x", [0.0], [2.0])
    store.flush()
    reply = client.get(f"/api/runs/{run.id}/series/phi")
    assert reply.status_code == 404
    known = "gamma, phi_s, n_c, gamma_flags, probe_x"
    assert reply.json()["detail"] == f"run {run.id} has no series 'phi'; known: {known}"
    assert client.get(f"/api/runs/{run.id}/series/probe_x").json()["v"] == [2.0]  # recorded: served
    empty = client.get(f"/api/runs/{run.id}/series/n_c")  # known, nothing yet: empty, not 404
    assert empty.status_code == 200 and empty.json()["t"] == []
    assert client.get("/api/runs/999/series/gamma").status_code == 404


def test_wait_returns_when_the_run_ends(client):
    store = client.app.state.store
    (run,) = store.create_runs([_row(status="running")])
    threading.Timer(0.5, lambda: store.set_run(run.id, status="completed")).start()
    t0 = time.monotonic()
    reply = client.get(f"/api/runs/{run.id}/wait", params={"timeout_s": 20})
    assert reply.status_code == 200 and reply.json()["status"] == "completed"
    assert time.monotonic() - t0 < 15  # it answered at the end, not at the timeout


def test_wait_times_out_with_the_run_as_it_is(client):
    store = client.app.state.store
    (running,) = store.create_runs([_row(status="running")])
    (done,) = store.create_runs([_row(status="failed")])
    assert client.get(f"/api/runs/{running.id}/wait", params={"timeout_s": 0.3}).json()["status"] == "running"
    assert client.get(f"/api/runs/{done.id}/wait").json()["status"] == "failed"  # over already: at once
    assert client.get("/api/runs/999/wait").status_code == 404
    assert client.get(f"/api/runs/{running.id}/wait", params={"timeout_s": 61}).status_code == 422
    assert client.get(f"/api/runs/{running.id}/wait", params={"timeout_s": 0}).status_code == 422
