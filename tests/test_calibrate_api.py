"""Calibration studies through the REST API on a real SQLite file: a refused study says why and creates
nothing, control needs the token, a started study is its own ``shakelab calibrate --resume`` process (a
fake launcher here), and a study's trials, best trial, importances and a saved material set read back.
The browser test draws the same study's page and saves its best trial from the button."""

import math

import httpx
import pytest
from fastapi.testclient import TestClient
from test_web_dashboards import _give_token, _running_service, _shot

from server.app import create_app
from server.calibrate import bench_target
from server.settings import Settings

TOKEN = "calibrate-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SPACE = {"parameters": {"k_n": {"low": 1.2e4, "high": 9.6e4, "scale": "log"},
                        "restitution_cube": {"low": 0.5, "high": 0.99}},
         "fixed": {"kt_over_kn": 0.004}}


class FakeProcess:
    pid = 4242

    def __init__(self):
        self.signals = []

    def poll(self):
        return None if not self.signals else 0

    def send_signal(self, sig):
        self.signals.append(sig)

    def wait(self, timeout=None):
        return 0


@pytest.fixture
def client(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, token=TOKEN, flush_interval_s=0.05))
    launched = []

    def launcher(cmd, env, log_path):
        proc = FakeProcess()
        launched.append((cmd, proc))
        return proc

    app.state.sweep_launcher = launcher
    with TestClient(app) as c:
        c.launched = launched
        yield c


def _stand_in(ctx, stage):
    from server.calibrate import StageResult

    m = ctx.materials
    point = {"lo": 1.0, "hi": 1.0, "exact": True}
    bound = {"lo": 3.0, "hi": None, "exact": False}  # τ_6 not reached: a lower bound
    terms = [{"observable": "tau_1", "gamma_f": 4.2, "trial": point,
              "target": {"lo": 1.49, "hi": 1.49, "exact": True}, "term": 0.16},
             {"observable": "tau_6", "gamma_f": 3.9, "trial": bound,
              "target": {"lo": 3.5, "hi": 3.5, "exact": True}, "term": 0.0}]
    return StageResult(math.log(m["k_n"] / 4e4) ** 2 + (m["restitution_cube"] - 0.8) ** 2, terms=terms,
                       peak_height_d={"4.2": 0.83, "3.9": 0.71})


def _study_with_trials(settings_dir, name="s1", n=4):
    from server.calibrate import CalibrationConfig, bench_target, open_study, run_study

    url = f"sqlite:///{settings_dir / 'shakelab.db'}"
    config = CalibrationConfig(space=SPACE, stages=1, lattice=6, realizations=1, sampler_seed=1, prep_s=0.05)
    study = open_study(url, name, config, bench_target())
    run_study(study, _stand_in, budget=n, progress=False)
    return study


@pytest.mark.parametrize(("body", "status", "says"), [
    ({"name": "a", "space": {"parameters": {"k_x": {"low": 1, "high": 2}}}, "budget": 2}, 422,
     "'k_x' is not a twin.scene.Materials field"),
    ({"name": "a", "space": {"parameters": {"k_n": {"low": 1, "high": 2e9}}}, "budget": 2}, 422,
     "outside its physical range"),
    ({"name": "a", "space": SPACE, "budget": 2, "target": "store:nothing"}, 422, "no sweep named 'nothing'"),
    ({"name": "a", "space": SPACE, "budget": 2, "scheduler": "host:1"}, 422, "tcp://"),
    ({"name": ".a", "space": SPACE, "budget": 2}, 422, "name"),
    ({"name": "a", "space": SPACE, "budget": 0}, 422, "budget"),
])
def test_refused_studies_say_why_and_create_nothing(client, body, status, says):
    reply = client.post("/api/calibrations", json=body, headers=AUTH)
    assert reply.status_code == status, reply.text
    assert says in reply.json()["detail"]
    if "scheduler" not in body:
        assert client.get("/api/calibrations").json()["items"] == []
    assert client.launched == []


def test_control_needs_the_token_and_unknown_studies_are_404(client):
    body = {"name": "a", "space": SPACE, "budget": 2}
    assert client.post("/api/calibrations", json=body).status_code == 401
    assert client.post("/api/calibrations/a/stop").status_code == 401
    reply = client.get("/api/calibrations/nothing")
    assert reply.status_code == 404 and "no calibration study named 'nothing'" in reply.json()["detail"]
    assert client.get("/api/calibrations/nothing/trials").status_code == 404
    reply = client.post("/api/calibrations/nothing/resume", json={"budget": 3}, headers=AUTH)
    assert reply.status_code == 404
    assert client.get("/api/material-sets/none").status_code == 404


def test_a_started_study_runs_as_its_own_process_and_stops(client):
    body = {"name": "contacts", "space": SPACE, "budget": 5, "lattice": 6, "stages": 1, "workers": 1}
    reply = client.post("/api/calibrations", json=body, headers=AUTH)
    assert reply.status_code == 202, reply.text
    assert reply.json()["running"] and reply.json()["pid"] == 4242
    (cmd, proc), = client.launched
    assert cmd[-9:] == ["calibrate", "--name", "contacts", "--resume", "--budget", "5", "--no-progress",
                        "--workers", "1"]
    s = client.get("/api/calibrations/contacts").json()
    assert s["config"]["lattice"] == 6 and s["running_here"] and s["done"] == 0
    assert (s["config"]["prep_s"], s["config"]["f_hz"]) == (5.0, 78.0)  # the bench's protocol
    assert [st["gamma_f"] for st in s["stages"]] == [[3.9, 4.2]]
    assert client.post("/api/calibrations", json={"name": "contacts", "space": SPACE, "budget": 5},
                       headers=AUTH).status_code == 409
    assert client.post("/api/calibrations/contacts/resume", json={"budget": 6},
                       headers=AUTH).status_code == 409  # running already
    stopped = client.post("/api/calibrations/contacts/stop", headers=AUTH)
    assert stopped.status_code == 200 and proc.signals and not stopped.json()["running_here"]


def test_trials_best_importances_and_a_saved_material_set(client, tmp_path):
    _study_with_trials(tmp_path)
    items = client.get("/api/calibrations").json()["items"]
    assert [i["name"] for i in items] == ["s1"] and items[0]["done"] == 4
    trials = client.get("/api/calibrations/s1/trials").json()["items"]
    assert [t["state"] for t in trials] == ["complete"] * 4
    assert set(trials[0]["params"]) == {"k_n", "restitution_cube"} and trials[0]["stage_reached"] == 1
    best = client.get("/api/calibrations/s1/best").json()
    assert best["best"]["value"] == min(t["value"] for t in trials)
    assert set(best["importances"]) == {"k_n", "restitution_cube"}
    assert best["target"]["tau_1"]["4.2"]["lo"] == pytest.approx(1.4 * (4.2 - 3.245) ** -1.35)
    assert client.post("/api/calibrations/s1/save-as", json={"material_set": "s1-best"}).status_code == 401
    saved = client.post("/api/calibrations/s1/save-as", json={"material_set": "s1-best"}, headers=AUTH)
    assert saved.status_code == 200 and saved.json()["origin"]["trial"] == best["best"]["number"]
    again = client.post("/api/calibrations/s1/save-as", json={"material_set": "s1-best"}, headers=AUTH)
    assert again.status_code == 409 and "exists" in again.json()["detail"]
    sets = client.get("/api/material-sets").json()["items"]
    assert [s["name"] for s in sets] == ["s1-best"]
    assert client.get("/api/material-sets/s1-best").json()["materials"]["kt_over_kn"] == 0.004


@pytest.mark.browser
def test_calibration_page_draws_a_study_and_saves_its_best(tmp_path, page):
    from server.database import make_engine, migrate

    data = tmp_path / "data"
    data.mkdir()
    migrate(make_engine(f"sqlite:///{data / 'shakelab.db'}"))
    _study_with_trials(data, "page-study", n=3)
    with _running_service(data) as base:
        page.goto(f"{base}/web/calibrate.html")
        page.click('[data-choose="page-study"]')
        page.wait_for_function("document.getElementById('study').dataset.trials === '3'")
        assert page.inner_text("#trials tbody").count("complete") == 3
        assert page.inner_text('#trials tbody [data-role="peak"]') == "3.9: 0.71, 4.2: 0.83"
        # the best trial's two times against the target's three laws; two parameters' importances
        page.wait_for_function("document.getElementById('plot-tau').dataset.points === '2'")
        page.wait_for_function("document.getElementById('plot-importance').dataset.bars === '2'")
        page.fill('[data-role="set-name"]', "from-page")
        page.click('[data-role="save"]')
        _give_token(page)
        page.wait_for_function("document.querySelector('[data-role=\"save-note\"]').textContent"
                               ".includes('as from-page')")
        _shot(page, "calibrate")
        # the new-study form: the service's refusal of a space shown as it says it
        page.click("#new-study summary")
        page.fill("#c-name", "bad-space")
        page.fill("#c-space", '{"parameters": {"k_x": {"low": 1, "high": 2}}}')
        page.click('#study-form button[type="submit"]')
        page.wait_for_function("document.getElementById('study-form-error').textContent"
                               ".includes(\"'k_x' is not a twin.scene.Materials field\")")
        assert httpx.get(f"{base}/api/calibrations", timeout=10).json()["items"][0]["name"] == "page-study"
        reply = httpx.get(f"{base}/api/material-sets/from-page", timeout=10)
        assert reply.status_code == 200 and reply.json()["materials"]["kt_over_kn"] == 0.004


def test_a_sweep_started_from_a_named_material_set(client, tmp_path):
    from server.calibrate import save_material_set
    from server.database import make_engine

    save_material_set(make_engine(f"sqlite:///{tmp_path / 'shakelab.db'}"), "soft",
                      {"k_n": 1.2e4, "restitution_cube": 0.9, "shared_contacts": True})
    body = {"gamma_f": "4.0", "realizations": 1, "lattice": 6, "duration": 0.5, "name": "from-set",
            "material_set": "soft", "materials": {"restitution_cube": 0.8}}
    reply = client.post("/api/sweeps", json=body, headers=AUTH)
    assert reply.status_code == 202, reply.text
    spec = client.get("/api/sweeps/from-set").json()["spec"]
    assert spec["materials"] == {"k_n": 1.2e4, "restitution_cube": 0.8, "shared_contacts": True}
    reply = client.post("/api/sweeps", json={**body, "material_set": "hard", "name": "x"}, headers=AUTH)
    assert reply.status_code == 422 and "no material set named 'hard'; known: soft" in reply.json()["detail"]


HOLDER = """
import signal, sys, time
from server.calibrate import claim_process
claim_process(sys.argv[1], "held")
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
print("held", flush=True)
time.sleep(120)
"""


def test_stop_reaches_a_study_started_from_a_terminal(client, tmp_path):
    """A ``shakelab calibrate`` on the service's data folder that the service did not start: its claim
    names its pid, the study shows it, and the stop sends it SIGTERM and waits for it to end."""
    import subprocess
    import sys

    from server.calibrate import CalibrationConfig, open_study

    open_study(f"sqlite:///{tmp_path / 'shakelab.db'}", "held", CalibrationConfig(space=SPACE, lattice=6),
               bench_target())
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path)], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert client.get("/api/calibrations/held").json()["processes"] == [holder.pid]
        reply = client.post("/api/calibrations/held/stop", headers=AUTH)
        assert reply.status_code == 200 and reply.json()["processes"] == []
        assert holder.wait(10) == 0
    finally:
        if holder.poll() is None:
            holder.kill()
