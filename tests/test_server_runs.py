"""Runs of each kind through the real app on a real SQLite file, with the real simulated bench (sped
up) and the real twin engine on a 3 × 3 scene: start, follow the stream, abort, list; what is stored
is what the quench procedure and the engine produced."""

import json
import math
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings

pytest.importorskip("drivers.quench")
pytest.importorskip("twin.engine")

TOKEN = "runs-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SPEED = 20.0


@pytest.fixture(scope="module", autouse=True)
def warm_twin():
    """Compile the twin's kernels here first (slow only on a cold numba cache), so the workers the
    service starts load them from the cache and the waits below measure the service, not numba."""
    from server.runner import warm_twin_kernels

    warm_twin_kernels()


@pytest.fixture
def client(tmp_path):
    settings = Settings(data_dir=tmp_path, token=TOKEN, sim_speedup=SPEED, flush_interval_s=0.1,
                        max_twin_workers=1)
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def produced(monkeypatch):
    """Spy on the real quench procedure: records every sample it hands to the service."""
    import drivers.quench as dq

    seen = []

    class RecordingProcedure(dq.QuenchProcedure):
        def __init__(self, *args, on_samples, **kwargs):
            def tee(samples):
                seen.extend(samples)
                on_samples(samples)
            super().__init__(*args, on_samples=tee, **kwargs)

    monkeypatch.setattr(dq, "QuenchProcedure", RecordingProcedure)
    return seen


def _wait(client, run_id, until, timeout=180.0):  # a cold numba cache compiles first
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        run = client.get(f"/api/runs/{run_id}").json()
        if until(run):
            return run
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} did not get there in {timeout} s: {run}")


def _over(run):
    return run["status"] not in ("queued", "running")


def _stream(client, run_id):
    out, msg = [], {}
    with client.stream("GET", f"/api/runs/{run_id}/stream") as s:
        for line in s.iter_lines():
            if line == "":
                if msg:
                    out.append((msg.get("event"), json.loads(msg.get("data", "null"))))
                msg = {}
            elif not line.startswith(":"):
                k, _, v = line.partition(": ")
                msg[k] = v
    return out


def _nan_equal(a, b):
    return len(a) == len(b) and all((x is None and (y is None or math.isnan(y))) or x == y
                                    for x, y in zip(a, b, strict=True))


def test_bench_run_is_stored_as_produced_streamed_and_exclusive(client, produced):
    reply = client.post("/api/runs", json={"kind": "bench", "gamma_f": 3.36, "prep_s": 0.5, "duration": 1.0},
                        headers=AUTH)
    assert reply.status_code == 201, reply.text
    run_id = reply.json()["id"]
    busy = client.post("/api/runs", json={"kind": "paired", "gamma_f": 3.4}, headers=AUTH)
    assert busy.status_code == 409 and busy.json()["run_id"] == run_id
    assert client.post("/api/runs", json={"kind": "bench", "gamma_f": 3.4}, headers=AUTH).status_code == 409
    assert client.get("/api/runs").json()["total"] == 1  # the refused requests created nothing
    messages = _stream(client, run_id)
    run = client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "completed", run["error"]
    assert run["instruments"]["accelerometer"]["model"].startswith("ADXL345")
    assert run["tau_m"]["censored"] is True and run["tau_m"]["value_s"] is None

    stored = client.get(f"/api/runs/{run_id}/series/gamma").json()
    assert len(produced) > 10
    assert stored["t"] == [s.t_s for s in produced]
    assert _nan_equal(stored["v"], [s.gamma for s in produced])
    assert _nan_equal(stored["sigma"], [s.sigma for s in produced])
    after = [v for t, v in zip(stored["t"], stored["v"], strict=True) if t > 0.3 and v is not None]
    assert abs(np.median(after) - 3.36) < 0.1

    streamed = [x for kind, d in messages if kind == "samples" and d["series"] == "gamma" for x in d["t"]]
    assert streamed == stored["t"]
    assert messages[0][0] == "status" and messages[-1] == ("end", {"status": "completed"})
    # the camera's feed (source "video") records until the run ends, so its events may follow the
    # procedure's last one
    kinds = [e["kind"] for e in client.get(f"/api/runs/{run_id}/events").json()["items"]
             if e["source"] != "video"]
    assert "relay_switched" in kinds and kinds[-1] == "safe"
    bench = client.get("/api/bench").json()
    assert bench["connected"] is True and bench["busy_run_id"] is None
    assert bench["identities"]["relay"]["model"]


def test_bench_abort_leaves_it_safe_and_keeps_the_data(client):
    run_id = client.post("/api/runs", json={"kind": "bench", "gamma_f": 3.36, "prep_s": 0.5, "duration": 60},
                         headers=AUTH).json()["id"]
    _wait(client, run_id, lambda r: (r["progress"]["t_s"] or -1) > 0.3)
    reply = client.post(f"/api/runs/{run_id}/abort", headers=AUTH)
    assert reply.status_code == 200
    assert reply.json()["status"] == "aborted"
    events = client.get(f"/api/runs/{run_id}/events").json()["items"]
    safe = [e for e in events if e["kind"] == "safe"]
    assert safe and safe[-1]["detail"] == {"problems": [], "status": "aborted"}
    assert len(client.get(f"/api/runs/{run_id}/series/gamma").json()["t"]) > 5
    # the bench is free again
    assert client.get("/api/bench").json()["busy_run_id"] is None


def test_twin_run_stores_the_observables_of_the_frames_it_wrote(client):
    from server.twin_worker import rdf_range
    from twin.frames import read_frames
    from twin.observables import EscapeTracker, LayerObservables

    run_id = client.post("/api/runs", json={"kind": "twin", "gamma_f": 3.5, "duration": 0.1, "lattice": 3},
                         headers=AUTH).json()["id"]
    messages = _stream(client, run_id)
    run = client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "completed", run["error"]
    frames = read_frames(client.app.state.store.get_run(run_id).frames_path)
    assert len(frames) >= 3
    first = frames[0]
    obs = LayerObservables(side=first.side, box=first.box, r_max=rdf_range(first.side, first.box))
    tracker = EscapeTracker(side=first.side)
    phi, n_c = [], []
    for fr in frames:
        phi.append(obs.compute(fr).phi_s)
        tracker.update(fr)
        n_c.append(tracker.n_c)
    stored_phi = client.get(f"/api/runs/{run_id}/series/phi_s").json()
    assert stored_phi["t"] == [float(fr.t) for fr in frames]
    assert stored_phi["v"] == phi
    assert client.get(f"/api/runs/{run_id}/series/n_c").json()["v"] == n_c
    gamma = client.get(f"/api/runs/{run_id}/series/gamma").json()
    assert gamma["t"] == stored_phi["t"]
    settled = [g for t, g in zip(gamma["t"], gamma["v"], strict=True) if t > 0.05]  # > 1 period + 6 τ
    assert settled and all(abs(g - 3.5) < 0.02 * 3.5 for g in settled), gamma
    listed = client.get(f"/api/runs/{run_id}/frames").json()["items"]
    assert [f["k"] for f in listed] == list(range(len(frames)))
    view = client.get(f"/api/runs/{run_id}/frames/1").json()
    np.testing.assert_array_equal(view["x"], frames[1].positions[:, 0])
    assert len(view["state"]) == 9 and set(view["state"]) <= {"solid", "liquid", "escaped"}
    streamed = [x for kind, d in messages if kind == "samples" and d["series"] == "phi_s" for x in d["v"]]
    assert streamed == phi
    assert [d["k"] for kind, d in messages if kind == "frame"] == list(range(len(frames)))
    assert run["tau_m"]["censored"] is True  # 0.1 s is far too short to melt
    assert client.get(f"/api/runs/{run_id}/rdf").json()["items"]


def test_twin_abort_and_a_queued_twin_beyond_the_worker_limit(client):
    body = {"kind": "twin", "gamma_f": 3.5, "duration": 600, "lattice": 3}  # still running when aborted
    first = client.post("/api/runs", json=body, headers=AUTH).json()["id"]
    second = client.post("/api/runs", json=body, headers=AUTH).json()["id"]
    _wait(client, first, lambda r: r["status"] == "running")
    _wait(client, first, lambda r: len(client.get(f"/api/runs/{first}/frames").json()["items"]) >= 2)
    assert client.get(f"/api/runs/{second}").json()["status"] == "queued"  # one worker at a time
    assert client.post(f"/api/runs/{second}/abort", headers=AUTH).json()["status"] == "aborted"
    aborted = client.post(f"/api/runs/{first}/abort", headers=AUTH).json()
    assert aborted["status"] == "aborted"
    assert len(client.get(f"/api/runs/{first}/series/phi_s").json()["t"]) >= 2
    assert client.get(f"/api/runs/{second}/series/phi_s").json()["t"] == []
    listed = client.get("/api/runs", params={"kind": "twin", "status": "aborted"}).json()
    assert {r["id"] for r in listed["items"]} == {first, second}


def test_paired_run_drives_the_twin_with_the_measured_gamma(client):
    reply = client.post("/api/runs", json={"kind": "paired", "gamma_f": 3.36, "prep_s": 0.3, "duration": 1.2,
                                           "lattice": 3}, headers=AUTH)
    assert reply.status_code == 201, reply.text
    bench = reply.json()
    assert bench["kind"] == "paired" and bench["role"] == "bench"
    twin_id = bench["linked_run_id"]
    twin = client.get(f"/api/runs/{twin_id}").json()
    assert twin["role"] == "twin" and twin["linked_run_id"] == bench["id"]
    bench_msgs = _stream(client, bench["id"])
    bench = client.get(f"/api/runs/{bench['id']}").json()
    assert bench["status"] == "completed", bench["error"]
    twin_msgs = _stream(client, twin_id)  # follows the twin half until it ends
    twin = client.get(f"/api/runs/{twin_id}").json()
    assert twin["status"] == "completed", twin["error"]
    streamed_gamma = [x for k, d in bench_msgs if k == "samples" and d["series"] == "gamma" for x in d["t"]]
    assert streamed_gamma == client.get(f"/api/runs/{bench['id']}/series/gamma").json()["t"]
    streamed_phi = [x for k, d in twin_msgs if k == "samples" and d["series"] == "phi_s" for x in d["v"]]
    assert streamed_phi == client.get(f"/api/runs/{twin_id}/series/phi_s").json()["v"]
    drive = [e for e in client.get(f"/api/runs/{twin_id}/events").json()["items"] if e["kind"] == "drive"]
    measured = drive[-1]["detail"]
    gamma = client.get(f"/api/runs/{bench['id']}/series/gamma").json()
    window = [v for t, v in zip(gamma["t"], gamma["v"], strict=True)
              if measured["window_s"][0] <= t <= measured["window_s"][1] and v is not None]
    assert measured["gamma_f"] == pytest.approx(float(np.median(window)), rel=1e-12)
    assert twin["protocol"]["label"] == "bench-measured"
    assert twin["protocol"]["segments"][1]["gamma"] == measured["gamma_f"]
    assert twin["protocol"]["segments"][1]["f_hz"] == 78.0
    assert len(client.get(f"/api/runs/{twin_id}/series/phi_s").json()["t"]) > 10
    paired = client.get("/api/runs", params={"kind": "paired"}).json()
    assert {r["id"] for r in paired["items"]} == {bench["id"], twin_id}


def test_aborting_a_paired_run_stops_both_halves(client):
    bench = client.post("/api/runs", json={"kind": "paired", "gamma_f": 3.36, "prep_s": 0.3, "duration": 600,
                                           "lattice": 3}, headers=AUTH).json()
    twin_id = bench["linked_run_id"]
    _wait(client, twin_id, lambda r: r["status"] == "running")
    _wait(client, twin_id, lambda r: len(client.get(f"/api/runs/{twin_id}/frames").json()["items"]) >= 2,
          timeout=180)
    reply = client.post(f"/api/runs/{bench['id']}/abort", headers=AUTH).json()
    assert reply["status"] == "aborted"
    # the twin stops at its next should_stop poll (the abort reply waits up to 20 s for it)
    assert _wait(client, twin_id, _over, timeout=60)["status"] == "aborted"
    assert any(e["kind"] == "drive" and "gamma_f" in e["detail"]
               for e in client.get(f"/api/runs/{twin_id}/events").json()["items"])


def test_a_clean_shutdown_interrupts_active_runs_and_leaves_the_bench_safe(tmp_path):
    settings = Settings(data_dir=tmp_path, token=TOKEN, sim_speedup=SPEED, flush_interval_s=0.1)
    with TestClient(create_app(settings)) as client:
        run_id = client.post("/api/runs", json={"kind": "bench", "gamma_f": 3.36, "prep_s": 0.5,
                                                "duration": 600}, headers=AUTH).json()["id"]
        _wait(client, run_id, lambda r: (r["progress"]["t_s"] or -1) > 0.2)
    with TestClient(create_app(settings)) as client:
        run = client.get(f"/api/runs/{run_id}").json()
        assert run["status"] == "interrupted"
        assert "shut down" in run["error"]
        safe = [e for e in client.get(f"/api/runs/{run_id}/events").json()["items"] if e["kind"] == "safe"]
        assert safe and safe[-1]["detail"]["problems"] == []
        assert len(client.get(f"/api/runs/{run_id}/series/gamma").json()["t"]) > 5


def test_manual_generators_wait_for_the_operator_through_the_api(tmp_path):
    """The simulated bench with its manual generators set by a person: every setting the procedure
    asks for appears as ``progress.awaiting_operator``; the run goes on only when it is confirmed."""
    settings = Settings(data_dir=tmp_path, token=TOKEN, sim_speedup=SPEED, flush_interval_s=0.1,
                        operator="service")
    with TestClient(create_app(settings)) as client:
        body = {"kind": "bench", "gamma_f": 3.36, "prep_s": 0.3, "duration": 0.5}
        run_id = client.post("/api/runs", json=body, headers=AUTH).json()["id"]
        asked = _wait(client, run_id, lambda r: r["progress"]["awaiting_operator"])
        question = asked["progress"]["awaiting_operator"]
        time.sleep(0.3)  # nothing moves while the operator has not answered
        assert client.get(f"/api/runs/{run_id}").json()["progress"]["awaiting_operator"] == question
        assert client.post(f"/api/runs/{run_id}/confirm", json={"ok": True}).status_code == 401
        answers = 0
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            run = client.get(f"/api/runs/{run_id}").json()
            if _over(run):
                break
            if run["progress"]["awaiting_operator"]:
                reply = client.post(f"/api/runs/{run_id}/confirm", json={"ok": True}, headers=AUTH)
                answers += reply.status_code == 200
            time.sleep(0.02)
        assert run["status"] == "completed", run["error"]
        assert answers >= 2
        kinds = [e["kind"] for e in client.get(f"/api/runs/{run_id}/events").json()["items"]]
        assert kinds.count("operator_answered") == answers == kinds.count("operator_asked")
        assert client.post(f"/api/runs/{run_id}/confirm", headers=AUTH).status_code == 409

        refused = client.post("/api/runs", json=body, headers=AUTH).json()["id"]
        _wait(client, refused, lambda r: r["progress"]["awaiting_operator"])
        client.post(f"/api/runs/{refused}/confirm", json={"ok": False}, headers=AUTH)
        run = _wait(client, refused, _over)
        assert run["status"] == "failed" and "did not confirm" in run["error"]
