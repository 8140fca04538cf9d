"""What a newcomer meets first, in headless Chromium against the real service: the demo run of the
new-quench page, the kernels' compilation said while a first twin run waits for it, the runs table's
columns, event details as text, one token for every tab, the g(r) guides, bench and twin markers on
the melting-time page, and the run page's word on runs the stored fit expects not to melt.

States that would take minutes to reach (a worker compiling, a dozen finished runs) are written into
the service's store by the test itself, through server.store (the service reads its runs from there).
The service, the browser and the page come from tests/test_web_dashboards.py.
"""

from __future__ import annotations

import json
import re
from datetime import timedelta
from pathlib import Path

import pytest
from test_web_dashboards import TOKEN, _api, _running_service, _shot

from twin.numba_cache import COMPILING_MESSAGE
from twin.presets import RUN_PRESETS

pytestmark = pytest.mark.browser
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """(base URL, Store) of a fresh service and a store on its database, for states set by the test."""
    from server.database import make_engine
    from server.runner import warm_twin_kernels
    from server.store import Store

    warm_twin_kernels()
    data = tmp_path_factory.mktemp("shakelab-newcomer")
    with _running_service(data) as base:
        store = Store(make_engine(f"sqlite:///{(data / 'shakelab.db').as_posix()}"))
        yield base, store


def _run(store, **values):
    """A run row written straight into the store (a twin run started at Γ_f unless said otherwise)."""
    from server.database import utcnow

    row = dict(kind="twin", role="twin", status="completed", gamma0=1.68, gamma_f=3.5, f0_hz=125.0, f_hz=60.0,
               prep_s=0.0, duration=30.0, lattice=6, model="spherocube", preset="draft", seed=0, protocol={})
    row.update(values)
    row.setdefault("started_at", utcnow() - timedelta(seconds=120))
    if row["status"] not in ("queued", "running"):
        row.setdefault("ended_at", row["started_at"] + timedelta(seconds=120))
    censored = row.pop("tau_m_censored", None)
    run = store.create_runs([row])[0]
    if censored is not None:
        store.set_run(run.id, tau_m_censored=censored)
    return run


def _with_token(pg, base):
    pg.goto(f"{base}/web/quench.html")
    pg.evaluate(f"localStorage.setItem('shakelab.token', {json.dumps(TOKEN)})")


def test_demo_fills_in_the_run_preset(lab, page):
    base, _ = lab
    demo = RUN_PRESETS["demo"]
    html = (ROOT / "web" / "quench.html").read_text(encoding="utf-8")
    fields = json.loads(re.search(r"data-fields='([^']+)'", html).group(1))
    assert fields == {"kind": "twin", **demo.fields(), "preset": demo.preset}, \
        "the demo of quench.html and twin.presets' differ"
    page.goto(f"{base}/web/quench.html")
    page.fill('[name="seed"]', "7")
    page.check('input[name="kind"][value="bench"]')
    page.click("#demo")
    assert page.is_checked('input[name="kind"][value="twin"]')
    for name in ("gamma_f", "lattice", "duration", "prep_s", "f_hz"):
        assert float(page.input_value(f'[name="{name}"]')) == float(fields[name]), name
    assert page.input_value('[name="preset"]') == demo.preset
    assert page.input_value('[name="seed"]') == ""  # the demo's own: seed 0, the service's default
    _shot(page, "quench-demo")


def test_compiling_is_said_on_the_runs_table_and_the_run_page(lab, page):
    base, store = lab
    compiling = {"t_s": None, "t_end_s": None, "rtf": None, "eta_s": None, "message": COMPILING_MESSAGE,
                 "compiling": True}
    run = _run(store, status="running", ended_at=None, progress=compiling)
    page.goto(f"{base}/")
    row = page.locator(f'tr[data-run="{run.id}"]')
    row.wait_for()
    assert COMPILING_MESSAGE in row.inner_text()
    page.goto(f"{base}/web/run.html?id={run.id}")
    text = page.locator('[data-role="progress-text"]')
    page.wait_for_function(
        "document.querySelector('[data-role=\"progress-text\"]').dataset.compiling === 'true'")
    assert text.inner_text() == COMPILING_MESSAGE  # no "t = –", no ETA
    _shot(page, "run-compiling")
    store.set_run(run.id, status="completed",
                  progress={"t_s": 30.0, "t_end_s": 30.0, "rtf": 0.5, "eta_s": 0.0})


def test_runs_table_duration_is_simulated_and_gamma_without_preparation(lab, page):
    base, store = lab
    plain = _run(store, gamma_f=3.25, duration=30.0)
    prepared = _run(store, gamma_f=3.4, prep_s=5.0, duration=12.0)
    page.goto(f"{base}/")
    cells = {}
    for run in (plain, prepared):
        row = page.locator(f'tr[data-run="{run.id}"]')
        row.wait_for()
        cells[run.id] = [c.inner_text() for c in row.locator("td").all()]
    headers = [h.inner_text() for h in page.locator("#runs thead th").all()]
    col = {h: i for i, h in enumerate(headers)}
    assert cells[plain.id][col["Γ₀ → Γ_f"]] == "3.25"  # no Γ₀ for a twin started at Γ_f
    assert cells[prepared.id][col["Γ₀ → Γ_f"]] == "1.68 → 3.40"
    assert cells[plain.id][col["duration"]] == "30.0 s"   # simulated, as everywhere else
    assert cells[prepared.id][col["duration"]] == "12.0 s"
    assert cells[plain.id][col["wall time"]] == "2.0 min"  # wall clock, its own column
    page.goto(f"{base}/web/run.html?id={plain.id}")
    page.locator('[data-role="params"]').wait_for()
    params = page.inner_text('[data-role="params"]')
    assert "Γ_f: 3.25" in params and "→" not in params.split("prep")[0]


def test_event_details_are_text_not_json(lab, page):
    base, store = lab
    run = _run(store, gamma_f=6.0, tau_m_s=11.0)
    store.add_event_now(run.id, 11.0000579, "melted",
                        {"tau_m_s": 11.00005792573841, "confirmed_at_s": 13.0000685}, "twin")
    store.add_event_now(run.id, None, "preset", {"preset": "draft", "k_n": 24000.0, "dt_s": 1.23456789e-05,
                                                 "model": "spherocube"}, "twin")
    store.add_event_now(run.id, 0.5, "generator_set", {"vpp": 0.9998332850802629, "f_hz": 78.0}, "bench")
    page.goto(f"{base}/web/run.html?id={run.id}")
    page.click('[data-role="events-card"] summary')
    page.wait_for_function("document.querySelectorAll('[data-role=\"events\"] tr').length === 3")
    text = page.inner_text('[data-role="events"]')
    assert "{" not in text and '"' not in text
    assert "τ_m: 11 s" in text and "confirmed at: 13 s" in text
    assert "dt: 1.235e-5 s" in text or "dt: 0.00001235 s" in text, text
    assert "Vpp: 0.9998" in text and "f: 78 Hz" in text
    _shot(page, "run-events")


def test_the_token_is_asked_once_for_every_tab(lab, browser):
    base, _ = lab
    context = browser.new_context()
    try:
        first = context.new_page()
        first.goto(f"{base}/")
        first.click("#token-set")
        first.locator("#token-dialog input").fill(TOKEN)
        first.click("#token-ok")
        first.wait_for_selector("#token-forget")
        second = context.new_page()
        second.goto(f"{base}/web/quench.html")
        second.wait_for_selector("#token-forget")  # the second tab knows it: nothing to ask
        second.click("#token-forget")
        first.wait_for_selector("#token-set")  # and forgetting it there reaches the first tab
    finally:
        context.close()


def test_rdf_guide_labels_do_not_overlap(lab, page):
    base, _ = lab
    # the default lattice (10 × 10), whose g(r) reaches 9.3 d: 2d and √5 d are a few pixels apart
    reply = _api(base, "POST", "/api/runs",
                 json={"kind": "twin", "gamma_f": 3.5, "duration": 0.1, "lattice": 10})
    assert reply.status_code == 201, reply.text
    run_id = reply.json()["id"]
    page.goto(f"{base}/web/run.html?id={run_id}")
    page.wait_for_function("document.querySelectorAll('[data-plot=\"rdf\"] .annotation').length >= 4",
                           timeout=420_000)
    boxes = page.evaluate("""() => [...document.querySelectorAll('[data-plot="rdf"] .annotation')]
        .map((a) => { const b = a.getBoundingClientRect();
                      return [a.textContent, b.left, b.right, b.top, b.bottom]; })""")
    guides = [b for b in boxes if b[0] in ("d", "√2 d", "2d", "√5 d")]
    assert len(guides) == 4, boxes
    for i, a in enumerate(guides):
        for b in guides[i + 1:]:
            apart = a[2] <= b[1] or b[2] <= a[1] or a[4] <= b[3] or b[4] <= a[3]
            assert apart, f"labels {a[0]!r} and {b[0]!r} overlap: {a[1:]} {b[1:]}"
    _shot(page, "run-rdf-guides")


def test_melting_page_marks_bench_and_twin_runs_apart(lab, page):
    base, store = lab
    _run(store, gamma_f=4.5, tau_m_s=8.0)
    _run(store, kind="bench", role="bench", gamma_f=3.6, prep_s=5.0, f_hz=78.0, duration=120.0, tau_m_s=40.0,
         lattice=10, model="spherocube")
    _run(store, kind="bench", role="bench", gamma_f=3.3, prep_s=5.0, f_hz=78.0, duration=120.0,
         tau_m_censored=True, tau_m_lower_s=120.0)
    page.goto(f"{base}/web/melting.html")
    page.wait_for_function("+document.body.dataset.points > 0")
    symbols = page.evaluate("""() => document.getElementById('plot-linear').data
        .filter((t) => t.meta && t.x.length).map((t) => [t.meta.role, t.meta.censored, t.marker.symbol])""")
    by_role = {}
    for role, censored, symbol in symbols:
        by_role.setdefault(role, set()).add((censored, symbol))
    assert {"bench", "twin"} <= set(by_role), symbols
    melted = {role: {s for c, s in v if not c} for role, v in by_role.items()}
    assert melted["bench"] and melted["twin"] and not (melted["bench"] & melted["twin"])
    _shot(page, "melting-bench-twin")


def test_run_page_says_when_the_fit_expects_no_melting(lab, page):
    base, store = lab
    # a dozen stored 4 × 4 runs on τ = 20 (Γ_f − 3)^−1.5 (± a few %), two of them lower bounds
    gammas = (3.4, 3.6, 3.8, 4.0, 4.3, 4.6, 5.0, 5.5, 6.0, 7.0)
    wobbles = (1.05, 0.96, 1.02, 0.97, 1.04, 0.98, 1.03, 0.95, 1.01, 0.99)
    for g, wobble in zip(gammas, wobbles, strict=True):
        _run(store, lattice=4, gamma_f=g, duration=300.0, tau_m_s=20.0 * (g - 3.0) ** -1.5 * wobble)
    for g in (3.05, 3.1):
        _run(store, lattice=4, gamma_f=g, duration=300.0, tau_m_censored=True, tau_m_lower_s=300.0)
    short = _run(store, lattice=4, gamma_f=3.2, duration=5.0, status="running", ended_at=None,
                 progress={"t_s": 1.0, "t_end_s": 5.0, "rtf": 0.5, "eta_s": 8.0})
    quick = _run(store, lattice=4, gamma_f=6.5, duration=30.0, status="running", ended_at=None,
                 progress={"t_s": 1.0, "t_end_s": 30.0, "rtf": 0.5, "eta_s": 58.0})
    page.goto(f"{base}/web/run.html?id={short.id}")
    expect = page.locator('[data-role="expect"]')
    expect.wait_for(state="visible", timeout=60_000)
    assert "Not expected to melt within its 5.00 s" in expect.inner_text()
    assert "4² spherocube" in expect.inner_text()
    _shot(page, "run-not-expected-to-melt")
    page.goto(f"{base}/web/run.html?id={quick.id}")
    page.wait_for_function(
        "document.querySelector('[data-role=\"expect\"]').dataset.expectedTauS !== undefined", timeout=60_000)
    assert not page.locator('[data-role="expect"]').is_visible()
    for run in (short, quick):
        store.set_run(run.id, status="aborted")
