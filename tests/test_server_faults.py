"""Faults the service was probed for (issue 49): query bounds that overflow the database, bodies read
before they are refused, input echoed at length, a fit broken by a run that never reached its quench,
operator marks outside the run, the bench after a crash, the OpenAPI contract against the replies,
and the smaller ones (sweep names, the bench's state, malformed JSON, the database password in the
log, Host headers)."""

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.routes.common import ID_MAX
from server.settings import Settings

TOKEN = "faults-token"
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


# -- integers bounded as the ids are -----------------------------------------------------------------

def _integer_parameters(schema: dict):
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            for p in op.get("parameters", []):
                s = p.get("schema", {})
                options = s.get("anyOf", [s])
                if any(o.get("type") == "integer" for o in options):
                    yield method, path, p, next(o for o in options if o.get("type") == "integer")


def test_every_integer_parameter_has_a_ceiling_the_database_holds(client):
    schema = client.get("/openapi.json").json()
    found = list(_integer_parameters(schema))
    assert any(p["name"] == "offset" for _, _, p, _ in found)
    for method, path, p, s in found:
        assert "maximum" in s and s["maximum"] <= ID_MAX, f"{method} {path} {p['name']}: {s}"


@pytest.mark.parametrize("offset", [2**63, 2**31])
def test_offset_beyond_the_ids_is_a_422_not_a_500(client, offset):
    reply = client.get(f"/api/runs?offset={offset}")
    assert reply.status_code == 422, reply.text
    assert reply.json()["errors"][0]["field"] == "offset"


def test_offset_at_the_ceiling_is_served(client):
    reply = client.get(f"/api/runs?offset={ID_MAX}")
    assert reply.status_code == 200, reply.text
    assert reply.json()["items"] == []


# -- sweep names are folder names under <data dir>/sweeps, never the folder itself or above it -------

@pytest.mark.parametrize("name", [".", "..", ".hidden"])
def test_sweep_names_of_dots_are_refused_everywhere(client, tmp_path, name):
    launched = []
    client.app.state.sweep_launcher = lambda cmd, env, log_path: launched.append(log_path)
    reply = client.post("/api/sweeps", json={"gamma_f": "3.5", "name": name}, headers=AUTH)
    assert reply.status_code == 422, reply.text
    assert reply.json()["errors"][0]["field"] == "name"
    assert not launched and not (tmp_path / "sweep.log").exists()
    quoted = name.replace(".", "%2E")
    assert client.get(f"/api/sweeps/{quoted}").status_code == 422
    assert client.post(f"/api/sweeps/{quoted}/resume", headers=AUTH).status_code == 422
    assert client.get(f"/api/fits/melting-time?sweep={quoted}").status_code == 422


@pytest.mark.parametrize("name", [".", "..", "..x", "é"])
def test_a_sweep_spec_refuses_names_that_are_not_plain_folder_names(name):
    from server.sweep import SweepError, SweepSpec

    with pytest.raises(SweepError, match="not beginning with '.'"):
        SweepSpec(gamma_f=(3.5,), realizations=1, lattice=4, duration_s=1.0, name=name)


def test_a_sweep_name_with_inner_dots_is_still_allowed(client):
    client.app.state.sweep_launcher = lambda cmd, env, log_path: None
    reply = client.post("/api/sweeps", json={"gamma_f": "3.5", "name": "v1.2-run_3", "lattice": 4,
                                             "duration": 1.0, "realizations": 1}, headers=AUTH)
    assert reply.status_code == 202, reply.text


# -- request bodies: a ceiling before anything is parsed, and refused input never echoed at length ---

def test_a_body_over_the_limit_is_a_413_before_the_token_is_looked_at(client):
    from server.guards import MAX_BODY_BYTES

    big = b"{" + b" " * MAX_BODY_BYTES + b"}"
    for headers in ({}, AUTH):  # without a token it is not a 401: nothing of the request was used
        reply = client.post("/api/runs", content=big, headers={**headers, "Content-Type": "application/json"})
        assert reply.status_code == 413, reply.text
        assert f"larger than {MAX_BODY_BYTES} bytes" in reply.json()["detail"]
    assert client.get("/api/runs").json()["total"] == 0


def test_a_chunked_body_is_cut_off_at_the_limit(client):
    from server.guards import MAX_BODY_BYTES

    sent = []

    def chunks():  # no Content-Length: the service counts what arrives
        yield b'{"kind": "twin", "gamma_f": 3.5, "text": "'
        for _ in range(4 * MAX_BODY_BYTES // 65536):
            sent.append(1)
            yield b"x" * 65536
        yield b'"}'

    reply = client.post("/api/runs", content=chunks(), headers={**AUTH, "Content-Type": "application/json"})
    assert reply.status_code == 413, reply.text
    assert "larger than" in reply.json()["detail"]
    assert client.get("/api/runs").json()["total"] == 0


def test_a_body_just_under_the_limit_is_read_and_validated(client):
    from server.guards import MAX_BODY_BYTES

    body = b'{"kind": "twin", "gamma_f": 3.5, "preset": "' + b"p" * (MAX_BODY_BYTES - 100) + b'"}'
    reply = client.post("/api/runs", content=body, headers={**AUTH, "Content-Type": "application/json"})
    assert reply.status_code == 422, reply.text
    assert reply.json()["errors"][0]["field"] == "preset"


@pytest.mark.parametrize(("path", "body", "field"), [
    ("/api/runs", {"kind": "twin", "gamma_f": "9" * 900_000 + "x"}, "gamma_f"),
    ("/api/runs", {"kind": "twin", "gamma_f": 3.5, "preset": "p" * 900_000}, "preset"),
    ("/api/runs", {"kind": "x" * 900_000, "gamma_f": 3.5}, "kind"),
    ("/api/sweeps", {"gamma_f": "3" * 900_000 + ":x"}, None),
])
def test_refused_input_is_not_echoed_at_length(client, path, body, field):
    reply = client.post(path, json=body, headers=AUTH)
    assert reply.status_code == 422, reply.text[:300]
    assert len(reply.content) < 2000, f"{len(reply.content)} bytes: {reply.text[:300]}"
    if field is not None:
        assert reply.json()["errors"][0]["field"] == field
    assert "characters" in reply.json()["detail"]  # it says how long the value was


def test_malformed_json_says_what_and_where(client):
    reply = client.post("/api/runs", content=b'{"kind": "twin", ',
                        headers={**AUTH, "Content-Type": "application/json"})
    assert reply.status_code == 422
    detail = reply.json()["detail"]
    assert detail.startswith("body: is not valid JSON: "), detail
    assert "at character 17" in detail and "JSON decode error" not in detail
    assert reply.json()["errors"] == [{"field": "body", "message": detail.removeprefix("body: ")}]


# -- a run that never got past its quench says nothing about τ_m; marks lie within the run ------------

def _fit_rows(store):
    """Runs a fit can identify (drawn from τ = 2.5 (Γ_f − 3.225)^−1.8), all ended after their quench."""
    import numpy as np

    from twin.fits import simulate_melting_times

    grid = np.repeat([3.3, 3.35, 3.4, 3.5, 3.6, 3.8], 4)
    g, tau, cens = simulate_melting_times(np.random.default_rng(3), grid, A=2.5, gamma_c=3.225, nu=1.8,
                                          sigma=0.3, t_max_s=220)
    return store.create_runs([_row(gamma_f=float(a), duration=220.0, tau_m_s=None if c else float(b),
                                   tau_m_lower_s=float(b) if c else None)
                              for a, b, c in zip(g, tau, cens, strict=True)])


def test_a_run_aborted_before_its_quench_stays_out_of_the_fit_and_is_named(client):
    pytest.importorskip("twin.fits")
    store = client.app.state.store
    fitted = _fit_rows(store)
    # as the bench stored a run aborted during its preparation (bound 0), and one stored without a bound
    early = store.create_runs([_row(kind="bench", role="bench", status="aborted", gamma_f=3.4, prep_s=5.0,
                                    progress={"t_s": -3.2}, tau_m_lower_s=0.0),
                               _row(kind="bench", role="bench", status="interrupted", gamma_f=3.5,
                                    prep_s=5.0, progress={"t_s": -1.0})])
    reply = client.get("/api/fits/melting-time")
    assert reply.status_code == 200, reply.text
    body = reply.json()
    assert {p["run_id"] for p in body["points"]} == {r.id for r in fitted}
    assert [x["run_id"] for x in body["left_out"]] == sorted((r.id for r in early), reverse=True)
    assert all("never got past its quench" in x["why"] for x in body["left_out"])
    from server.routes.fits import melting_points

    left_out = []  # τ_{N_c}: neither is censored at a time before its quench
    points = melting_points(store, n_c=1, left_out=left_out)
    assert {p["run_id"] for p in points} == {r.id for r in fitted}
    assert {x["run_id"] for x in left_out} == {r.id for r in early}


def test_a_fit_of_only_such_runs_says_which_were_left_out(client):
    store = client.app.state.store
    (run,) = store.create_runs([_row(kind="bench", role="bench", status="aborted", progress={"t_s": -2.0},
                                     tau_m_lower_s=0.0)])
    reply = client.get("/api/fits/melting-time")
    assert reply.status_code == 422
    assert f"run {run.id}: it never got past its quench" in reply.json()["detail"]
    assert reply.json()["errors"] == []


def test_a_bench_run_aborted_before_its_quench_gets_no_bound(tmp_path):
    pytest.importorskip("drivers.quench")
    settings = Settings(data_dir=tmp_path, token=TOKEN, flush_interval_s=0.05)
    with TestClient(create_app(settings)) as client:
        body = {"kind": "bench", "gamma_f": 3.36, "prep_s": 30, "duration": 5}
        run_id = client.post("/api/runs", json=body, headers=AUTH).json()["id"]
        reply = client.post(f"/api/runs/{run_id}/abort", headers=AUTH)
        assert reply.status_code == 200 and reply.json()["status"] == "aborted", reply.text
        assert reply.json()["tau_m"] == {"value_s": None, "censored": False, "lower_bound_s": None}


def _covered_run(store, **over):
    """A finished bench run whose data covers −2 … 10 s."""
    (run,) = store.create_runs([_row(kind="bench", role="bench", status="aborted", prep_s=2.0,
                                     duration=120.0, progress={"t_s": 10.0}, tau_m_lower_s=10.0,
                                     **over)])
    store.set_run(run.id, tau_m_censored=True)
    store.append_samples(run.id, "gamma", [-2.0, 0.0, 10.0], [1.68, 3.4, 3.4])
    store.flush()
    return run


@pytest.mark.parametrize(("kind", "t_s", "allowed"), [
    ("melted", -100.0, "0 < t_s ≤ 10 s"),
    ("melted", 1e308, "0 < t_s ≤ 10 s"),
    ("melted", -1.0, "0 < t_s ≤ 10 s"),
    ("melted", 10.5, "0 < t_s ≤ 10 s"),
    ("cube_escaped", -3.0, "-2 ≤ t_s ≤ 10 s"),
    ("note", 11.0, "-2 ≤ t_s ≤ 10 s"),
])
def test_a_mark_outside_the_time_the_run_covered_is_refused(client, kind, t_s, allowed):
    store = client.app.state.store
    run = _covered_run(store)
    reply = client.post(f"/api/runs/{run.id}/events", json={"kind": kind, "t_s": t_s}, headers=AUTH)
    assert reply.status_code == 422, reply.text
    body = reply.json()
    assert body["detail"].startswith("t_s: ") and allowed in body["detail"], body["detail"]
    assert body["errors"] == [{"field": "t_s", "message": body["detail"].removeprefix("t_s: ")}]
    after = client.get(f"/api/runs/{run.id}").json()
    assert after["tau_m"] == {"value_s": None, "censored": True, "lower_bound_s": 10.0}
    assert after["n_escaped"] == 0 and client.get(f"/api/runs/{run.id}/events").json()["items"] == []


def test_marks_within_the_run_are_taken_and_a_run_with_nothing_recorded_takes_none_with_a_time(client):
    store = client.app.state.store
    run = _covered_run(store)
    for kind, t_s in (("cube_escaped", -2.0), ("note", 10.0), ("melted", 10.0), ("note", None)):
        reply = client.post(f"/api/runs/{run.id}/events", json={"kind": kind, "t_s": t_s}, headers=AUTH)
        assert reply.status_code == 201, reply.text
    assert client.get(f"/api/runs/{run.id}").json()["tau_m"]["value_s"] == 10.0
    (queued,) = store.create_runs([_row(status="queued")])
    reply = client.post(f"/api/runs/{queued.id}/events", json={"kind": "melted", "t_s": 1.0}, headers=AUTH)
    assert reply.status_code == 422 and "recorded nothing yet" in reply.json()["detail"]
    assert client.post(f"/api/runs/{queued.id}/events", json={"kind": "note", "text": "lid on"},
                       headers=AUTH).status_code == 201


def test_a_live_run_takes_a_mark_at_its_time_now_not_only_at_its_last_data(client):
    from datetime import timedelta

    from server.database import utcnow

    store = client.app.state.store
    (run,) = store.create_runs([_row(kind="bench", role="bench", status="running", prep_s=2.0, duration=120.0,
                                     progress={"t_s": 5.0, "rtf": 1.0})])
    store.set_run(run.id, last_data_at=utcnow() - timedelta(seconds=2))  # its data came 2 s ago
    url = f"/api/runs/{run.id}/events"
    assert client.post(url, json={"kind": "cube_escaped", "t_s": 6.5}, headers=AUTH).status_code == 201
    reply = client.post(url, json={"kind": "melted", "t_s": 60.0}, headers=AUTH)
    assert reply.status_code == 422 and "0 < t_s ≤ 7" in reply.json()["detail"], reply.text


def test_a_mark_is_withdrawn_with_the_token_leaving_a_record(client):
    store = client.app.state.store
    run = _covered_run(store)
    url = f"/api/runs/{run.id}/events"
    escape = client.post(url, json={"kind": "cube_escaped", "t_s": 3.0}, headers=AUTH).json()
    first = client.post(url, json={"kind": "melted", "t_s": 6.0}, headers=AUTH).json()
    second = client.post(url, json={"kind": "melted", "t_s": 8.0, "text": "all liquid"}, headers=AUTH).json()
    got = client.get(f"/api/runs/{run.id}").json()
    assert got["tau_m"]["value_s"] == 6.0 and got["n_escaped"] == 1

    withdraw = f"{url}/{first['seq']}/withdraw"
    assert client.post(withdraw).status_code == 401
    assert client.post(withdraw, headers={"Authorization": "Bearer wrong"}).status_code == 403
    reply = client.post(withdraw, json={"reason": "the camera froze"}, headers=AUTH)
    assert reply.status_code == 201, reply.text
    record = reply.json()
    assert record["kind"] == "withdrawn"
    assert record["detail"] == {"seq": first["seq"], "kind": "melted", "t_s": 6.0, "text": "",
                                "reason": "the camera froze"}
    # τ_m goes to the mark still standing, and once that is withdrawn back to the run's bound
    assert client.get(f"/api/runs/{run.id}").json()["tau_m"]["value_s"] == 8.0
    assert client.post(f"{url}/{second['seq']}/withdraw", headers=AUTH).status_code == 201
    assert client.get(f"/api/runs/{run.id}").json()["tau_m"] == {"value_s": None, "censored": True,
                                                                 "lower_bound_s": 10.0}
    assert client.post(f"{url}/{escape['seq']}/withdraw", headers=AUTH).status_code == 201
    assert client.get(f"/api/runs/{run.id}").json()["n_escaped"] == 0
    # the marks stay in the events, each followed later by its withdrawal
    kinds = [e["kind"] for e in client.get(url).json()["items"]]
    assert kinds == ["cube_escaped", "melted", "melted", "withdrawn", "withdrawn", "withdrawn"]

    again = client.post(withdraw, headers=AUTH)
    assert again.status_code == 409 and "withdrawn already" in again.json()["detail"]
    assert client.post(f"{url}/{record['seq']}/withdraw", headers=AUTH).status_code == 409
    assert client.post(f"{url}/999/withdraw", headers=AUTH).status_code == 404


def test_a_withdrawn_escape_does_not_count_for_tau_nc(client):
    store = client.app.state.store
    run = _covered_run(store)
    url = f"/api/runs/{run.id}/events"
    mark = client.post(url, json={"kind": "cube_escaped", "t_s": 3.0}, headers=AUTH).json()
    from server.routes.fits import melting_points

    assert melting_points(store, kind="bench", n_c=1)[0]["censored"] is False
    client.post(f"{url}/{mark['seq']}/withdraw", headers=AUTH)
    (point,) = melting_points(store, kind="bench", n_c=1)
    assert (point["run_id"], point["tau_s"], point["censored"]) == (run.id, 10.0, True)


def test_a_bench_event_cannot_be_withdrawn(client):
    store = client.app.state.store
    run = _covered_run(store)
    ev = store.add_event_now(run.id, 0.0, "relay_switched", {}, "bench")
    reply = client.post(f"/api/runs/{run.id}/events/{ev.id}/withdraw", headers=AUTH)
    assert reply.status_code == 409 and "not an operator's mark" in reply.json()["detail"]


# -- the bench after a crash ---------------------------------------------------------------------------

def _left_active(tmp_path):
    """A store as a kill -9 leaves it: a bench run and a twin run 'running', their last data committed."""
    import time

    from server.database import make_engine, migrate
    from server.store import Store

    engine = make_engine(f"sqlite:///{tmp_path / 'shakelab.db'}")
    migrate(engine)
    store = Store(engine)
    bench, twin, early = store.create_runs([
        _row(kind="bench", role="bench", status="running", prep_s=5.0, duration=120.0),
        _row(status="running", duration=20.0), _row(kind="bench", role="bench", status="queued")])
    store.update_run_batched(bench.id, progress={"t_s": 12.0})
    store.append_samples(bench.id, "gamma", [-5.0, 0.0, 12.5], [1.68, 3.4, 3.4])
    store.append_samples(twin.id, "phi_s", [0.0, 3.0], [1.0, 0.9])
    store.flush()
    last = {r.id: store.get_run(r.id).last_data_at for r in (bench, twin)}
    engine.dispose()
    time.sleep(0.05)  # the restart comes later than the last data
    return bench.id, twin.id, early.id, last


def test_runs_left_active_are_made_safe_bounded_and_end_at_their_last_data(tmp_path, monkeypatch):
    pytest.importorskip("drivers.bench")
    import drivers.bench

    bench_id, twin_id, early_id, last = _left_active(tmp_path)
    opened = []
    real_open = drivers.bench.open_bench

    def watched_open(kind, config=None):
        bench = real_open(kind, config)
        real_safe = bench.safe
        bench.safe = lambda: opened.append(kind) or real_safe()
        return bench

    monkeypatch.setattr(drivers.bench, "open_bench", watched_open)
    with TestClient(create_app(Settings(data_dir=tmp_path, token=TOKEN))) as client:
        assert opened and opened[0] == "sim"  # the bench was opened and its safe path called
        runs = {i: client.get(f"/api/runs/{i}").json() for i in (bench_id, twin_id, early_id)}
        events = {i: client.get(f"/api/runs/{i}/events").json()["items"] for i in runs}
    assert all(r["status"] == "interrupted" for r in runs.values())
    assert runs[bench_id]["tau_m"] == {"value_s": None, "censored": True, "lower_bound_s": 12.5}
    assert runs[twin_id]["tau_m"] == {"value_s": None, "censored": True, "lower_bound_s": 3.0}
    assert runs[early_id]["tau_m"] == {"value_s": None, "censored": False, "lower_bound_s": None}
    from datetime import UTC, datetime

    for i in (bench_id, twin_id):
        ended = datetime.fromisoformat(runs[i]["ended_at"])
        assert ended == last[i].replace(tzinfo=UTC), (ended, last[i])
    safe = [e for e in events[bench_id] if e["kind"] == "safe"]
    assert safe == [{"seq": safe[0]["seq"], "t_s": None, "kind": "safe", "source": "service",
                     "detail": {"problems": [], "status": "interrupted", "when": "start-up"}}]
    assert [e for e in events[early_id] if e["kind"] == "safe"]  # it held the bench too (queued)
    assert not [e for e in events[twin_id] if e["kind"] == "safe"]  # a twin run drives no bench


def test_a_bench_that_cannot_be_opened_after_a_crash_is_recorded_so(tmp_path, monkeypatch):
    pytest.importorskip("drivers.bench")
    import drivers.bench

    bench_id, *_ = _left_active(tmp_path)

    def broken(kind, config=None):
        raise OSError("no such port /dev/ttyUSB0")

    monkeypatch.setattr(drivers.bench, "open_bench", broken)
    with TestClient(create_app(Settings(data_dir=tmp_path, token=TOKEN))) as client:
        events = client.get(f"/api/runs/{bench_id}/events").json()["items"]
    (safe,) = [e for e in events if e["kind"] == "safe"]
    assert "could not be opened" in safe["detail"]["problems"][0]
    assert "/dev/ttyUSB0" in safe["detail"]["problems"][0]


def test_a_clean_start_opens_no_bench(tmp_path, monkeypatch):
    pytest.importorskip("drivers.bench")
    import drivers.bench

    monkeypatch.setattr(drivers.bench, "open_bench", lambda *a, **k: pytest.fail("the bench was opened"))
    with TestClient(create_app(Settings(data_dir=tmp_path, token=TOKEN))) as client:
        assert client.get("/api/health").status_code == 200


# -- the bench's state without opening it; the database password; Host headers -----------------------

def test_the_bench_state_is_reported_without_opening_the_bench(client, monkeypatch):
    pytest.importorskip("drivers.bench")
    import drivers.bench

    opened = []
    monkeypatch.setattr(drivers.bench, "open_bench",
                        lambda *a, **k: opened.append(a) or pytest.fail("the bench was opened"))
    for _ in range(3):
        reply = client.get("/api/bench")
        assert reply.status_code == 200, reply.text
    assert opened == []
    assert reply.json() == {"kind": "sim", "busy_run_id": None, "connected": None, "identities": None,
                            "error": None, "checked_at": None}


def test_the_bench_state_is_what_the_start_up_saw(tmp_path):
    pytest.importorskip("drivers.bench")
    _left_active(tmp_path)
    with TestClient(create_app(Settings(data_dir=tmp_path, token=TOKEN))) as client:
        state = client.get("/api/bench").json()
    assert state["connected"] is True and state["identities"]["relay"]["model"]
    assert state["checked_at"] is not None and state["error"] is None


def test_the_start_up_line_does_not_print_the_database_password(tmp_path, monkeypatch, capsys):
    import types

    import uvicorn

    import server.app
    from server.commands import serve

    url = "postgresql+psycopg://lab:s3cr%40t-pw@db.example.org:5432/shakelab"
    monkeypatch.setenv("SHAKELAB_DATABASE_URL", url)
    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path))
    monkeypatch.setattr(server.app, "create_app",
                        lambda settings: types.SimpleNamespace(state=types.SimpleNamespace()))
    monkeypatch.setattr(uvicorn.Server, "run", lambda self, *a, **k: None)
    assert serve.run(types.SimpleNamespace(host=None, port=None)) == 0
    out = capsys.readouterr()
    assert "s3cr" not in out.out + out.err
    assert "postgresql+psycopg://lab:***@db.example.org:5432/shakelab" in out.out


@pytest.fixture
def named(tmp_path):
    settings = Settings(data_dir=tmp_path, token=TOKEN, host="shakelab-box",
                        allowed_hosts="lab-pc.example.org, Other.Example")
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "lab-pc.example.org.evil.example",
                                  "localhost.evil.example", "127.0.0.1.nip.io"])
def test_a_host_name_the_service_does_not_have_gets_400(named, host):
    for method, path in (("get", "/api/runs"), ("get", "/api/health"), ("get", "/"), ("post", "/api/runs")):
        reply = getattr(named, method)(path, headers={"Host": host, **AUTH})
        assert reply.status_code == 400, (path, reply.text)
        detail = reply.json()["detail"]
        assert "is not a name of this service" in detail and "SHAKELAB_ALLOWED_HOSTS" in detail
    assert named.get("/api/runs", headers={"Host": "localhost"}).json()["total"] == 0  # nothing was made


@pytest.mark.parametrize("host", ["localhost", "localhost:8000", "127.0.0.1", "127.0.0.1:8000", "[::1]:8000",
                                  "shakelab-box", "shakelab-box:8000", "lab-pc.example.org",
                                  "LAB-PC.example.org:80", "other.example", "192.168.1.20:8000"])
def test_local_names_addresses_the_bind_host_and_configured_names_are_served(named, host):
    reply = named.get("/api/health", headers={"Host": host})
    assert reply.status_code == 200, reply.text


def test_a_request_without_host_is_refused(named):
    import asyncio

    sent = []

    async def call():
        scope = {"type": "http", "method": "GET", "path": "/api/health", "raw_path": b"/api/health",
                 "query_string": b"", "headers": [], "http_version": "1.1", "scheme": "http",
                 "server": ("127.0.0.1", 8000), "client": ("127.0.0.1", 5000), "root_path": ""}

        async def receive():
            return {"type": "http.request", "body": b"", "more_body": False}

        async def send(message):
            sent.append(message)

        await named.app(scope, receive, send)

    asyncio.run(call())
    assert sent[0]["status"] == 400


def test_a_malformed_allowed_hosts_setting_stops_start_up(monkeypatch):
    from server.settings import SettingsError, load_settings

    monkeypatch.setenv("SHAKELAB_ALLOWED_HOSTS", "lab-pc, *.example.org")
    with pytest.raises(SettingsError,
                       match=r"SHAKELAB_ALLOWED_HOSTS=lab-pc, \*\.example\.org: .*not a host name"):
        load_settings()
