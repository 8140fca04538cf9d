"""The REST API on a real SQLite file: validation (422 naming the field, nothing half-created), 404,
the control token (401/403, reads open), listing with filters, operator marks, series and event
cursors, and the stream's resume from a cursor."""

import json
import os
import stat
import threading

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings

TOKEN = "test-token-123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def _row(**over):
    row = dict(kind="twin", role="twin", status="completed", gamma0=1.68, gamma_f=3.5, f0_hz=125.0,
               f_hz=60.0, prep_s=0.0, duration=5.0, lattice=4, model="spherocube", preset="standard",
               seed=0, protocol={"segments": []})
    row.update(over)
    return row


@pytest.fixture
def client(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, token=TOKEN, flush_interval_s=0.05))) as c:
        yield c


@pytest.mark.parametrize(("body", "field", "allowed"), [
    ({"kind": "twin", "gamma_f": 13.0}, "gamma_f", "12"),
    ({"kind": "bench", "gamma_f": 7.0}, "gamma_f", "6"),
    ({"kind": "paired", "gamma_f": 3.0, "gamma0": 6.5}, "gamma0", "6"),
    ({"kind": "twin", "gamma_f": -0.1}, "gamma_f", "0"),
    ({"kind": "bench", "gamma_f": 3.0, "gamma0": 9}, "gamma0", "6"),
    ({"kind": "bench", "gamma_f": 3.0, "f_hz": 1281}, "f_hz", "1280"),
    ({"kind": "bench", "gamma_f": 3.0, "prep_s": 0}, "prep_s", "> 0"),
    ({"kind": "paired", "gamma_f": 0.0}, "gamma_f", "> 0"),
    ({"kind": "bench", "gamma_f": 3.0, "f0_hz": 0.0}, "f0_hz", "1"),
    ({"kind": "twin", "gamma_f": 3.0, "duration": 0}, "duration", "0"),
    ({"kind": "twin", "gamma_f": 3.0, "duration": 1e6}, "duration", "3600"),
    ({"kind": "twin", "gamma_f": 3.0, "prep_s": -1}, "prep_s", "0"),
    ({"kind": "twin", "gamma_f": 3.0, "lattice": 500}, "lattice", "30"),
    ({"kind": "twin", "gamma_f": 3.0, "model": "sphere"}, "model", "spherocube"),
    ({"kind": "twin", "gamma_f": 3.0, "preset": "turbo"}, "preset", "standard"),
    ({"kind": "twin", "gamma_f": 3.0, "seed": -3}, "seed", "0"),
    ({"kind": "laser", "gamma_f": 3.0}, "kind", "paired"),
    ({"kind": "twin"}, "gamma_f", "required"),
    ({"kind": "twin", "gamma_f": 3.0, "gamma": 2}, "gamma", "not a field"),
])
def test_bad_request_names_the_field_and_creates_nothing(client, body, field, allowed):
    reply = client.post("/api/runs", json=body, headers=AUTH)
    assert reply.status_code == 422, reply.text
    detail = reply.json()["detail"]
    assert isinstance(detail, str)
    assert detail.startswith(f"{field}:") or f"; {field}:" in detail, detail
    assert allowed.lower() in detail.lower(), detail
    assert [e["field"] for e in reply.json()["errors"]] == [field]
    assert client.get("/api/runs").json()["total"] == 0


def test_frequency_ceiling_is_the_bench_procedures():
    from server.schemas import F_MAX_HZ, F_MIN_HZ

    limits = pytest.importorskip("drivers.funcgen").GeneratorLimits()
    config = pytest.importorskip("drivers.bench").BenchConfig()
    assert F_MIN_HZ == limits.f_min_hz
    # the quench procedure's own ceiling: the generators' and 0.4 × the accelerometer's data rate
    assert F_MAX_HZ == min(limits.f_max_hz, 0.8 * config.odr_hz / 2)


def test_unknown_run_is_404_everywhere(client):
    for path in ("/api/runs/42", "/api/runs/42/series/gamma", "/api/runs/42/events", "/api/runs/42/rdf",
                 "/api/runs/42/frames", "/api/runs/42/frames/0", "/api/runs/42/stream"):
        assert client.get(path).status_code == 404, path
    assert client.post("/api/runs/42/abort", headers=AUTH).status_code == 404
    assert client.post("/api/runs/42/events", json={"kind": "note"}, headers=AUTH).status_code == 404


def test_control_needs_the_token_and_reads_do_not(client):
    store = client.app.state.store
    (run,) = store.create_runs([_row()])
    controls = [("/api/runs", {"kind": "twin", "gamma_f": 3.0}),
                (f"/api/runs/{run.id}/abort", None),
                (f"/api/runs/{run.id}/events", {"kind": "note", "text": "hi"})]
    for path, body in controls:
        assert client.post(path, json=body).status_code == 401, path
        assert client.post(path, json=body, headers={"Authorization": "Bearer wrong"}).status_code == 403
        assert client.post(path, json=body, headers={"Authorization": f"Basic {TOKEN}"}).status_code == 401
    assert client.get("/api/runs").json()["total"] == 1  # nothing was started
    assert client.get(f"/api/runs/{run.id}/events").json()["items"] == []
    for path in ("/api/runs", f"/api/runs/{run.id}", f"/api/runs/{run.id}/series/gamma", "/api/health",
                 f"/api/runs/{run.id}/events", "/openapi.json", "/docs"):
        assert client.get(path).status_code == 200, path


def test_token_is_generated_once_stored_private_and_reused(tmp_path, capsys):
    app = create_app(Settings(data_dir=tmp_path))
    token = app.state.token
    printed = capsys.readouterr().err
    assert token in printed
    path = tmp_path / "token"
    assert path.read_text().strip() == token
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    again = create_app(Settings(data_dir=tmp_path))
    assert again.state.token == token
    assert token not in capsys.readouterr().err  # printed once only
    assert create_app(Settings(data_dir=tmp_path, token="from-env")).state.token == "from-env"


def test_list_filters_and_pages_newest_first(client):
    store = client.app.state.store
    store.create_runs([_row(kind="bench", role="bench", gamma_f=3.3), _row(gamma_f=3.5),
                       _row(gamma_f=4.0, status="failed"), _row(gamma_f=3.6)])
    page = client.get("/api/runs", params={"limit": 2}).json()
    assert page["total"] == 4
    assert [r["id"] for r in page["items"]] == [4, 3]
    second = client.get("/api/runs", params={"limit": 2, "offset": 2}).json()
    assert [r["id"] for r in second["items"]] == [2, 1]
    assert [r["id"] for r in client.get("/api/runs", params={"kind": "bench"}).json()["items"]] == [1]
    assert [r["id"] for r in client.get("/api/runs", params={"status": "failed"}).json()["items"]] == [3]
    sel = client.get("/api/runs", params={"gamma_f_min": 3.4, "gamma_f_max": 3.7}).json()
    assert [r["id"] for r in sel["items"]] == [4, 2] and sel["total"] == 2
    assert client.get("/api/runs", params={"limit": 0}).status_code == 422


def test_operator_marks_count_escapes_set_tau_m_and_page_by_cursor(client):
    store = client.app.state.store
    (run,) = store.create_runs([_row(kind="bench", role="bench", duration=120.0)])  # covered 0 … 120 s
    url = f"/api/runs/{run.id}/events"
    first = client.post(url, json={"kind": "cube_escaped", "t_s": 12.5}, headers=AUTH)
    assert first.status_code == 201
    client.post(url, json={"kind": "note", "text": "lid tapped"}, headers=AUTH)
    client.post(url, json={"kind": "melted", "t_s": 101.0}, headers=AUTH)
    assert client.post(url, json={"kind": "exploded"}, headers=AUTH).status_code == 422
    got = client.get(url).json()
    assert [e["kind"] for e in got["items"]] == ["cube_escaped", "note", "melted"]
    assert got["items"][1]["detail"] == {"text": "lid tapped"}
    later = client.get(url, params={"since": first.json()["seq"]}).json()
    assert [e["kind"] for e in later["items"]] == ["note", "melted"]
    assert client.get(url, params={"since": got["cursor"]}).json()["items"] == []
    body = client.get(f"/api/runs/{run.id}").json()
    assert body["n_escaped"] == 1
    assert body["tau_m"] == {"value_s": 101.0, "censored": False, "lower_bound_s": None}


def test_series_cursor_returns_only_newer_samples_and_nan_as_null(client):
    store = client.app.state.store
    (run,) = store.create_runs([_row()])
    store.append_samples(run.id, "gamma", [-1.0, -0.5], [1.68, np.nan], [0.01, 0.02])
    store.flush()
    a = client.get(f"/api/runs/{run.id}/series/gamma").json()
    assert a["t"] == [-1.0, -0.5] and a["v"] == [1.68, None] and a["sigma"] == [0.01, 0.02]
    store.append_samples(run.id, "gamma", [0.0], [3.36], [0.03])
    store.flush()
    b = client.get(f"/api/runs/{run.id}/series/gamma", params={"since": a["cursor"]}).json()
    assert b["t"] == [0.0] and b["v"] == [3.36] and b["cursor"] > a["cursor"]
    c = client.get(f"/api/runs/{run.id}/series/gamma", params={"since": b["cursor"]}).json()
    assert c["t"] == [] and c["cursor"] == b["cursor"]
    empty = client.get(f"/api/runs/{run.id}/series/phi_s").json()
    assert empty == {"name": "phi_s", "t": [], "v": [], "sigma": None, "cursor": 0}


def _messages(lines):
    msg, out = {}, []
    for line in lines:
        if line == "":
            if msg:
                out.append(msg)
            msg = {}
        elif not line.startswith(":"):
            key, _, value = line.partition(": ")
            msg[key] = value
    return out


def test_stream_sends_everything_and_resumes_from_a_cursor_without_repeats(client):
    store = client.app.state.store
    (run,) = store.create_runs([_row(status="running")])
    expected = []

    def produce():
        for k in range(30):
            t = [k * 0.01]
            expected.append(t[0])
            store.append_samples(run.id, "phi_s", t, [1.0 - k / 30])
            if k % 10 == 9:
                store.add_event(run.id, k * 0.01, "cube_escaped", {"cube": k})
            store.flush()
        store.set_run(run.id, status="completed")

    feeder = threading.Thread(target=produce)
    feeder.start()
    with client.stream("GET", f"/api/runs/{run.id}/stream") as s:
        msgs = _messages(s.iter_lines())
    feeder.join()
    assert msgs[0]["event"] == "status" and msgs[-1]["event"] == "end"
    t_all = [x for m in msgs if m["event"] == "samples" for x in json.loads(m["data"])["t"]]
    assert t_all == expected
    events = [e for m in msgs if m["event"] == "events" for e in json.loads(m["data"])["items"]]
    assert [e["detail"]["cube"] for e in events] == [9, 19, 29]
    # a client that dropped after the tenth sample message resumes from its id
    sample_msgs = [m for m in msgs if m["event"] == "samples"]
    cut = sample_msgs[9]["id"]
    with client.stream("GET", f"/api/runs/{run.id}/stream", headers={"Last-Event-ID": cut}) as s:
        rest = _messages(s.iter_lines())
    t_rest = [x for m in rest if m["event"] == "samples" for x in json.loads(m["data"])["t"]]
    assert t_rest == expected[10:]
    seen_before = {e["seq"] for m in msgs[: msgs.index(sample_msgs[9]) + 1] if m["event"] == "events"
                   for e in json.loads(m["data"])["items"]}
    ev_rest = [e["seq"] for m in rest if m["event"] == "events" for e in json.loads(m["data"])["items"]]
    assert sorted(seen_before | set(ev_rest)) == [e["seq"] for e in events]
    assert not seen_before & set(ev_rest)
    with client.stream("GET", f"/api/runs/{run.id}/stream", params={"cursor": cut}) as s:
        assert [m["id"] for m in _messages(s.iter_lines())] == [m["id"] for m in rest]
    assert client.get(f"/api/runs/{run.id}/stream", params={"cursor": "x.y"}).status_code == 422
    too_big = f"{2**40}.0.0.0"
    assert client.get(f"/api/runs/{run.id}/stream", headers={"Last-Event-ID": too_big}).status_code == 422
    assert client.get(f"/api/runs/{2**40}").status_code == 422


def test_unparseable_bench_config_stops_start_up_with_one_line(monkeypatch):
    from server.settings import SettingsError, load_settings

    monkeypatch.setenv("SHAKELAB_BENCH_CONFIG", "{not json")
    with pytest.raises(SettingsError) as info:
        load_settings()
    assert str(info.value).startswith("SHAKELAB_BENCH_CONFIG={not json: cannot be parsed")
    assert "BenchConfig" in str(info.value) and "\n" not in str(info.value)
    monkeypatch.setenv("SHAKELAB_BENCH_CONFIG", '{"generators": "scpi2ch"}')
    assert load_settings().bench_config == {"generators": "scpi2ch"}
