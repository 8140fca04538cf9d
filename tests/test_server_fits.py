"""GET /api/fits/melting-time over stored runs: τ_m from the runs (censored ones as lower bounds),
τ_{N_c} from escape events, filters, a 422 that says why, and the fit saved in the store."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.app import create_app
from server.settings import Settings
from server.tables import Fit

pytest.importorskip("twin.fits")
from twin.fits import fit_melting_time, simulate_melting_times  # noqa: E402


def _row(gamma_f, tau, censored, **over):
    row = dict(kind="twin", role="twin", status="completed", gamma0=1.68, gamma_f=float(gamma_f),
               f0_hz=125.0, f_hz=60.0, prep_s=0.0, duration=220.0, lattice=10, model="spherocube",
               preset="standard", seed=0, protocol={"segments": []},
               tau_m_s=None if censored else float(tau),
               tau_m_lower_s=float(tau) if censored and tau is not None else None)
    row.update(over)
    return row


@pytest.fixture
def client(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, token="t"))) as c:
        yield c


def test_fit_over_stored_runs_matches_the_fit_of_their_points(client):
    rng = np.random.default_rng(3)
    grid = np.repeat([3.3, 3.35, 3.4, 3.5, 3.6, 3.8], 5)
    g, tau, cens = simulate_melting_times(rng, grid, A=2.5, gamma_c=3.225, nu=1.8, sigma=0.3, t_max_s=220)
    store = client.app.state.store
    store.create_runs([_row(a, b, c) for a, b, c in zip(g, tau, cens, strict=True)])
    # runs that must not count: another model, a run that failed before melting, one still running
    store.create_runs([_row(3.4, 1.0, False, model="wireframe"), _row(3.4, 5.0, True, status="failed"),
                       _row(3.4, None, True, status="running", tau_m_lower_s=None)])
    reply = client.get("/api/fits/melting-time", params={"kind": "twin", "model": "spherocube"})
    assert reply.status_code == 200, reply.text
    body = reply.json()
    assert len(body["points"]) == grid.size
    assert sorted(p["censored"] for p in body["points"]) == sorted(bool(c) for c in cens)
    expected = fit_melting_time(g, tau, cens).to_dict()
    assert body["gamma_c"] == pytest.approx(expected["gamma_c"], rel=1e-6)
    assert body["nu"] == pytest.approx(expected["nu"], rel=1e-6)
    assert 3.0 < body["gamma_c"] < 3.3
    assert set(body["ci"]) >= {"gamma_c", "nu", "A"} and body["alternative"]["aic"] is not None
    with Session(store.engine) as s:
        assert s.scalar(select(func.count()).select_from(Fit)) == 1


def test_fit_refuses_with_the_reason_when_nothing_melted(client):
    store = client.app.state.store
    assert client.get("/api/fits/melting-time").status_code == 422  # no runs at all
    store.create_runs([_row(x, 220.0, True) for x in (3.3, 3.4, 3.5, 3.6)])
    reply = client.get("/api/fits/melting-time")
    assert reply.status_code == 422
    assert "censored" in reply.json()["detail"] or "melted" in reply.json()["detail"]


def test_tau_nc_uses_the_kth_escape_and_censors_runs_with_fewer(client):
    store = client.app.state.store
    runs = store.create_runs([_row(3.4, None, True, tau_m_lower_s=20.0),
                              _row(3.6, None, True, tau_m_lower_s=20.0)])
    for t in (1.0, 2.0, 3.0):
        store.add_event(runs[0].id, t, "cube_escaped", {"cube": int(t)})
    store.add_event(runs[1].id, 0.5, "cube_escaped", {"cube": 0})
    store.flush()
    from server.routes.fits import melting_points

    points = {p["run_id"]: p for p in melting_points(store, n_c=2)}
    assert points[runs[0].id]["tau_s"] == 2.0 and not points[runs[0].id]["censored"]
    assert points[runs[1].id]["censored"] and points[runs[1].id]["tau_s"] == 20.0


def test_tau_nc_of_a_run_with_a_video_counts_the_videos_escapes_only(client):
    """The operator's marks of a filmed run are the cross-check of the video's escapes, not more
    cubes: counted together, the 2nd escape would come at the operator's 1.1 s instead of 2.0 s."""
    store = client.app.state.store
    bench = dict(kind="bench", role="bench", tau_m_lower_s=20.0)
    run, marked_only = store.create_runs([_row(3.4, None, True, **bench), _row(3.4, None, True, **bench)])
    for t in (1.0, 2.0):
        store.add_event(run.id, t, "cube_escaped", {"n_c": int(t)}, "video")
    store.add_event(run.id, 1.1, "cube_escaped", {}, "operator")
    for t in (0.7, 1.5):
        store.add_event(marked_only.id, t, "cube_escaped", {}, "operator")
    store.flush()
    from server.routes.fits import melting_points

    points = {p["run_id"]: p for p in melting_points(store, kind="bench", n_c=2)}
    assert points[run.id]["tau_s"] == 2.0
    assert points[marked_only.id]["tau_s"] == 1.5  # without a video the marks are the measurement


def test_a_sweep_selects_its_own_runs_and_an_unknown_one_is_named(client):
    """Two sweeps at two frictions in one store: each fit uses its own sweep's runs only."""
    rng = np.random.default_rng(5)
    grid = np.repeat([3.3, 3.4, 3.5, 3.6, 3.8], 4)
    store = client.app.state.store
    members = {}
    for name, gamma_c in (("full", 3.225), ("halved", 3.0)):
        g, tau, cens = simulate_melting_times(rng, grid, A=2.5, gamma_c=gamma_c, nu=1.8, sigma=0.3,
                                              t_max_s=220)
        runs = store.create_runs([_row(a, b, c) for a, b, c in zip(g, tau, cens, strict=True)])
        for run in runs:
            store.add_event_now(run.id, None, "sweep", {"sweep": name, "realization": 0, "spec": {}}, "sweep")
        members[name] = {run.id for run in runs}
    store.create_runs([_row(3.4, 1.0, False)])  # in no sweep
    gamma_c = {}
    for name, ids in members.items():
        body = client.get("/api/fits/melting-time", params={"sweep": name}).json()
        points = body["points"]
        assert {p["run_id"] for p in points} == ids and len(points) == len(ids)
        expected = fit_melting_time([p["gamma_f"] for p in points], [p["tau_s"] for p in points],
                                    [p["censored"] for p in points]).to_dict()
        assert body["gamma_c"] == pytest.approx(expected["gamma_c"], rel=1e-9)
        gamma_c[name] = body["gamma_c"]
    assert gamma_c["halved"] < gamma_c["full"]  # the two sets were drawn 0.225 apart
    assert len(client.get("/api/fits/melting-time").json()["points"]) == 2 * grid.size + 1
    reply = client.get("/api/fits/melting-time", params={"sweep": "third"})
    assert reply.status_code == 422
    assert "no sweep named 'third'" in reply.json()["detail"] and "full, halved" in reply.json()["detail"]
