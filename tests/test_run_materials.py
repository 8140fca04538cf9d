"""A twin or paired run's contact materials (POST /api/runs ``materials``, ``material_set``): stored with
the run, in its JSON, given to its twin worker; the refusals name what is allowed."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.runner import RunManager
from server.settings import Settings

TOKEN = "materials-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def spawned(monkeypatch):
    """The runs' threads are not started: what each would run is recorded instead."""
    calls = []
    monkeypatch.setattr(RunManager, "_spawn", lambda self, target, *args: calls.append((target, args)))
    return calls


@pytest.fixture
def client(tmp_path, spawned):
    settings = Settings(data_dir=tmp_path, token=TOKEN, flush_interval_s=0.05)
    with TestClient(create_app(settings), base_url="http://localhost") as c:
        yield c


def _twin_spec(client, run_id: int) -> dict:
    """The spec the run's twin worker would be given."""
    run = client.app.state.store.get_run(run_id)
    return client.app.state.runner._twin_spec(run, run.protocol)


def _refused(reply) -> dict:
    assert reply.status_code == 422, reply.text
    return reply.json()


def test_a_twin_run_stores_its_materials_and_gives_them_to_its_worker(client, spawned):
    materials = {"shared_contacts": True, "friction_wall": 0.3}
    body = {"kind": "twin", "gamma_f": 3.5, "duration": 0.05, "lattice": 4, "materials": materials}
    reply = client.post("/api/runs", json=body, headers=AUTH)
    assert reply.status_code == 201, reply.text
    run = reply.json()
    assert run["materials"] == materials
    assert client.get(f"/api/runs/{run['id']}").json()["materials"] == materials
    assert _twin_spec(client, run["id"])["materials"] == materials
    assert len(spawned) == 1
    # a run without materials: the defaults, {}
    plain = client.post("/api/runs", json={"kind": "twin", "gamma_f": 3.5, "lattice": 4}, headers=AUTH).json()
    assert plain["materials"] == {} and _twin_spec(client, plain["id"])["materials"] == {}


def test_a_material_set_then_the_requests_materials_over_it(client):
    from server.calibrate import save_material_set

    save_material_set(client.app.state.engine, "best", {"friction_cube": 0.3, "friction_wall": 0.25})
    body = {"kind": "twin", "gamma_f": 3.5, "lattice": 4, "material_set": "best",
            "materials": {"friction_wall": 0.4}}
    reply = client.post("/api/runs", json=body, headers=AUTH)
    assert reply.status_code == 201, reply.text
    assert reply.json()["materials"] == {"friction_cube": 0.3, "friction_wall": 0.4}
    refused = _refused(client.post("/api/runs", json={**body, "material_set": "nope"}, headers=AUTH))
    assert refused["errors"][0]["field"] == "material_set"
    assert "nope" in refused["detail"] and "known: best" in refused["detail"]
    # the set's fields with an override that makes them invalid together: Materials' own message
    refused = _refused(client.post("/api/runs", json={**body, "materials": {"friction_wall": -1}},
                                   headers=AUTH))
    assert refused["errors"][0]["field"] == "materials"


def test_a_paired_run_gives_its_twin_half_the_materials(client):
    body = {"kind": "paired", "gamma_f": 3.5, "lattice": 4, "materials": {"shared_contacts": True}}
    reply = client.post("/api/runs", json=body, headers=AUTH)
    assert reply.status_code == 201, reply.text
    bench = reply.json()
    assert bench["materials"] == {}  # the bench half: real cubes
    twin = client.get(f"/api/runs/{bench['linked_run_id']}").json()
    assert twin["role"] == "twin" and twin["materials"] == {"shared_contacts": True}
    assert _twin_spec(client, twin["id"])["materials"] == {"shared_contacts": True}


def test_unknown_fields_and_values_materials_refuses(client):
    base = {"kind": "twin", "gamma_f": 3.5, "lattice": 4}
    refused = _refused(client.post("/api/runs", json={**base, "materials": {"stiffness": 1.0}}, headers=AUTH))
    (error,) = refused["errors"]
    assert error["field"] == "materials"
    assert "stiffness" in error["message"] and "allowed:" in error["message"]
    assert "friction_wall" in error["message"] and "shared_contacts" in error["message"]
    from twin.scene import Materials

    try:
        Materials(friction_wall=-1.0)
    except ValueError as exc:
        own = str(exc)
    refused = _refused(client.post("/api/runs", json={**base, "materials": {"friction_wall": -1.0}},
                                   headers=AUTH))
    assert refused["errors"][0]["field"] == "materials" and own in refused["errors"][0]["message"]
    assert client.get("/api/runs").json()["total"] == 0  # nothing created


@pytest.mark.parametrize("field,value", [("materials", {"shared_contacts": True}), ("material_set", "best")])
def test_a_bench_run_takes_no_materials(client, field, value):
    refused = _refused(client.post("/api/runs", json={"kind": "bench", "gamma_f": 3.5, field: value},
                                   headers=AUTH))
    (error,) = refused["errors"]
    assert error["field"] == field and "only for twin and paired runs" in error["message"]
    assert client.get("/api/runs").json()["total"] == 0


def test_a_sweeps_runs_store_its_materials(client):
    from server.schemas import run_out
    from server.sweep import SweepSpec, plan_sweep

    store = client.app.state.store
    spec = SweepSpec(gamma_f=(3.5,), realizations=1, lattice=4, duration_s=0.05,
                     materials={"shared_contacts": True})
    (planned,) = plan_sweep(store, spec)
    assert run_out(store.get_run(planned.run_id))["materials"] == {"shared_contacts": True}


def test_a_real_twin_run_is_built_with_its_materials(tmp_path):
    """The worker process builds its scene with the run's materials: its preset event reports the k_n
    asked for (a 4 × 4 run of 0.05 s; the standard preset keeps k_n)."""
    settings = Settings(data_dir=tmp_path, token=TOKEN, flush_interval_s=0.05)
    with TestClient(create_app(settings), base_url="http://localhost") as c:
        body = {"kind": "twin", "gamma_f": 3.5, "duration": 0.05, "lattice": 4, "materials": {"k_n": 3.0e4}}
        reply = c.post("/api/runs", json=body, headers=AUTH)
        assert reply.status_code == 201, reply.text
        run_id = reply.json()["id"]
        for _ in range(20):  # the first run on a machine compiles the kernels (minutes)
            run = c.get(f"/api/runs/{run_id}/wait", params={"timeout_s": 30}).json()
            if run["status"] not in ("queued", "running"):
                break
        assert run["status"] == "completed", run["error"]
        events = c.get(f"/api/runs/{run_id}/events").json()["items"]
        (preset,) = [e["detail"] for e in events if e["kind"] == "preset"]
        assert preset["k_n"] == 3.0e4
