"""The dashboards in headless Chromium against the real service on a temporary SQLite file.

The service runs as ``shakelab serve`` in a subprocess (simulated bench, a fresh data folder, a known
token); Chromium is Debian's, launched with the flags that keep it off the network. Nothing of the
API is faked: the pages talk to the same routes the command line does. Screenshots of every page
land in ``test-artifacts/`` (git-ignored) for a person to look at.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts"
TOKEN = "browser-test-token"
# A twin run's worker compiles the numba kernels first when the cache (.cache/numba) is cold — a fresh
# clone, or kernels just edited — which took minutes on the loaded 2-core machine. The service fixture
# compiles them beforehand (warm_twin_kernels); the waits for a twin still allow a cold worker, whose
# kernels may differ from the warmed ones.
COLD_START_S = 420
# A twin quench small enough for the test budget, long enough (seconds of wall time) to watch it live:
# 2 × 2 cubes for 60 s, 20-40 s of wall time at the real-time factors seen (1.5-3), so that the store's
# batched writes, every 0.5 s, reach the page in many steps. 10 s of it once ran out between two polls
# of a fresh-clone CI (the page showed no Φ_s point while running, then the completed run).
LIVE_RUN = {"gamma_f": "3.6", "duration": "60", "lattice": "2"}
# Long enough to be still running when the test's second abort click comes, however fast the twin: the
# 2 × 2 twin runs at a real-time factor near 3 (120 s of it once ended in 45 s, before the click)
LONG_RUN = {"kind": "twin", "gamma_f": 3.6, "duration": 1800.0, "lattice": 2}
PAIRED_RUN = {"kind": "paired", "gamma_f": 3.4, "prep_s": 1.5, "duration": 3.0, "lattice": 2}
# A simulated bench quench of seconds (real time): 1 s at Γ₀, then 10 s at Γ_f — long enough that the
# marks and the watch start while it runs on a loaded machine (LIVE_RUN's 10 s once ran out unseen).
BENCH_PREP_S, BENCH_DURATION_S = 1.0, 10.0
BENCH_RUN = {"gamma_f": "3.4", "prep_s": str(BENCH_PREP_S), "duration": str(BENCH_DURATION_S)}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _running_service(data: Path, port: int | None = None, **extra_env):
    """``shakelab serve`` on ``port`` (default: a free one) with its data in ``data``; yields the base
    URL. Its log is printed if it fails to come up."""
    port = port or _free_port()
    env = dict(os.environ, SHAKELAB_DATA_DIR=str(data), SHAKELAB_TOKEN=TOKEN, SHAKELAB_HOST="127.0.0.1",
               SHAKELAB_PORT=str(port), SHAKELAB_BENCH="sim", SHAKELAB_DATABASE_URL="", **extra_env)
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))
    log = open(data / "service.log", "a+")
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve"], cwd=ROOT, env=env,
                            stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    try:
        while True:
            if proc.poll() is not None:
                log.seek(0)
                pytest.fail(f"the service exited with {proc.returncode}:\n{log.read()[-3000:]}")
            try:
                if httpx.get(f"{base}/api/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                log.seek(0)
                pytest.fail(f"the service did not answer /api/health within 60 s:\n{log.read()[-3000:]}")
            time.sleep(0.2)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    """Base URL of a freshly started service (simulated bench and operator, temporary SQLite)."""
    from server.runner import warm_twin_kernels

    # compile (or load) the twin's kernels into the shared numba cache here, so that a cold cache
    # is not charged to the waits for a live run
    warm_twin_kernels()
    with _running_service(tmp_path_factory.mktemp("shakelab-data")) as base:
        yield base


def _shot(pg, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    pg.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def _api(service, method, path, **kw):
    kw.setdefault("timeout", 10)
    return httpx.request(method, f"{service}{path}", headers={"Authorization": f"Bearer {TOKEN}"}, **kw)


def _give_token(pg) -> None:
    dialog = pg.locator("#token-dialog")
    dialog.wait_for(state="visible")
    dialog.locator("input").fill(TOKEN)
    dialog.locator("#token-ok").click()


def _fill_quench(pg, kind: str, fields: dict) -> None:
    pg.check(f'input[name="kind"][value="{kind}"]')
    for name, value in fields.items():
        pg.fill(f'[name="{name}"]', value)


def _watch(pg, drop_when: str, timeout_s: float = COLD_START_S) -> list[dict]:
    """Poll the run page until the run is over; cut its stream once, when series ``drop_when``
    ("gamma" or "phi") first has points while the run is running. Returns what was seen."""
    seen = []
    dropped = False
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = pg.evaluate("""() => {
            const root = document.querySelector('[data-status]');
            const n = (name) => +(document.querySelector(`[data-plot="${name}"]`)?.dataset.points || 0);
            return {status: root ? root.dataset.status : null, gamma: n('gamma'), phi: n('phi_s')};
        }""")
        seen.append(state)
        if state["status"] == "running" and state[drop_when] > 0 and not dropped:
            # cut the stream as a network failure would; the page must resume without gaps
            pg.evaluate("window.shakelabViews[0].stream.drop()")
            dropped = True
        if state["status"] not in (None, "queued", "running"):
            break
        time.sleep(0.1)
    assert dropped, f"never saw {drop_when} points while running: {seen[-5:]}"
    return seen


def test_invalid_form_shows_the_services_message_next_to_the_field(service, page):
    page.goto(f"{service}/web/quench.html")
    _fill_quench(page, "twin", {"gamma_f": "13", "lattice": "1"})
    page.click("#start")
    _give_token(page)  # the first control action asks for the token
    gamma_err = page.locator('[data-error-for="gamma_f"]')
    gamma_err.wait_for(state="visible")
    page.wait_for_function("document.querySelector('[data-error-for=\"gamma_f\"]').textContent.length > 0")
    # the text is the service's: a twin's Γ_f ≤ 12 and lattice ≥ 2 (server/schemas.py)
    assert "12" in gamma_err.inner_text()
    assert "2" in page.inner_text('[data-error-for="lattice"]')
    assert page.get_attribute('[name="gamma_f"]', "aria-invalid") == "true"
    assert page.inner_text('[data-error-for="duration"]') == ""
    assert page.evaluate("localStorage.getItem('shakelab.token')") == TOKEN
    _shot(page, "quench-form-invalid")
    # kept for the session: a second submission does not ask again
    page.fill('[name="gamma_f"]', "14")
    page.click("#start")
    page.wait_for_function("document.querySelector('[data-error-for=\"gamma_f\"]').textContent.includes('14')")
    assert not page.locator("#token-dialog").is_visible()
    assert page.url.endswith("/web/quench.html")


def test_twin_run_from_the_form_streams_live_completes_and_is_tabled_and_fitted(service, page):
    page.goto(f"{service}/web/quench.html")
    page.evaluate(f"localStorage.setItem('shakelab.token', {json.dumps(TOKEN)})")
    _fill_quench(page, "twin", {k: v for k, v in LIVE_RUN.items() if v})
    page.click("#start")
    page.wait_for_url("**/web/run.html?id=*")
    run_id = int(page.url.rsplit("=", 1)[1])

    # Watch the page while the run goes: Φ_s points must appear, in several steps, before it is over.
    seen = _watch(page, drop_when="phi")
    final = seen[-1]["status"]
    assert final == "completed", f"run {run_id} ended {final}; watched {seen[-5:]}"
    live = [s for s in seen if s["status"] == "running"]
    assert len({s["phi"] for s in live if s["phi"] > 0}) >= 2, f"Φ_s did not arrive live: {live[-5:]}"
    # The twin's Γ (its floor's, per plate period at each frame) arrives live too, beside the protocol's line.
    assert len({s["gamma"] for s in live if s["gamma"] > 0}) >= 2, f"Γ did not arrive live: {live[-5:]}"
    names = page.evaluate("document.querySelector('[data-plot=\"gamma\"]').data.map((tr) => tr.name)")
    assert "Γ commanded (protocol)" in names

    # After the end (and one dropped connection) the page holds exactly the stored series: no gap, no repeat.
    page.wait_for_function("document.querySelector('[data-role=\"live\"]')?.textContent === 'ended'")
    page.wait_for_timeout(600)  # one redraw period
    for name in ("gamma", "phi_s", "n_c"):
        stored = _api(service, "GET", f"/api/runs/{run_id}/series/{name}").json()
        shown = page.evaluate(f"window.shakelabViews[0].series['{name}'].t")
        assert len(stored["t"]) > 0
        assert shown == pytest.approx(stored["t"]), f"{name}: page and store differ"
    run = _api(service, "GET", f"/api/runs/{run_id}").json()
    tau_text = page.inner_text('[data-role="tau"]')
    assert tau_text != "–"
    if run["tau_m"]["censored"]:
        assert tau_text.startswith("not melted by")
    _shot(page, "run-twin-completed")

    # the runs table shows it completed with its τ_m (or lower bound)
    page.goto(f"{service}/")
    row = page.locator(f'tr[data-run="{run_id}"]')
    row.wait_for()
    assert row.get_attribute("data-status") == "completed"
    assert row.locator("td.tau").inner_text() == tau_text
    _shot(page, "runs-table")
    page.fill('[name="lattice"]', "3")  # a filter no run matches
    page.wait_for_function(f"!document.querySelector('tr[data-run=\"{run_id}\"]')")
    page.fill('[name="lattice"]', "2")
    row.wait_for()

    # and the melting-time page draws it as a point (a lower bound if it did not melt)
    page.goto(f"{service}/web/melting.html?kind=twin")
    page.wait_for_function("+(document.body.dataset.points || 0) >= 1")
    ids = page.evaluate("""() => document.getElementById('plot-linear').data
        .flatMap((tr) => (tr.customdata || []).map((id) => [id, tr.marker && tr.marker.symbol]))""")
    symbols = {rid: sym for rid, sym in ids}
    assert run_id in symbols
    assert (symbols[run_id] == "arrow-bar-up") == run["tau_m"]["censored"]
    _shot(page, "melting-time")


def test_abort_a_running_run(service, page):
    reply = _api(service, "POST", "/api/runs", json=LONG_RUN)
    assert reply.status_code == 201, reply.text
    run_id = reply.json()["id"]
    page.goto(f"{service}/web/run.html?id={run_id}")
    page.evaluate(f"localStorage.setItem('shakelab.token', {json.dumps(TOKEN)})")
    page.wait_for_selector('[data-status="running"]', timeout=30_000)
    # a runs table opened while the run goes must follow it without being reloaded (opened before the
    # clicks: the first click arms the button for 4 s only, and a busy machine can take that long to
    # load a page)
    table = page.context.new_page()
    table.goto(f"{service}/")
    table.wait_for_selector(f'tr[data-run="{run_id}"][data-status="running"]')
    table.evaluate("window.sameDocument = true")  # gone if the table were reloaded
    abort = page.locator('[data-role="abort"]')
    abort.click()
    assert _api(service, "GET", f"/api/runs/{run_id}").json()["status"] == "running"  # one click only arms it
    abort.click()
    page.wait_for_selector('[data-status="aborted"]', timeout=COLD_START_S * 1000)
    assert _api(service, "GET", f"/api/runs/{run_id}").json()["status"] == "aborted"
    assert abort.is_hidden()
    _shot(page, "run-aborted")
    table.wait_for_selector(f'tr[data-run="{run_id}"][data-status="aborted"]', timeout=10_000)
    assert table.evaluate("window.sameDocument === true")
    table.close()


def test_live_jmak_overlay_recovers_a_known_decay(service, page):
    page.goto(f"{service}/web/run.html")  # no id: the page says so, its scripts are loaded
    assert "no run given" in page.inner_text("#run-root")
    got = page.evaluate("""() => {
        const t = [], v = [];
        for (let i = 0; i <= 400; i++) { const x = i * 0.05; t.push(x); v.push(jmak.model(x, 0.4, 3.0)); }
        const early = jmak.fit(t.slice(0, 70), v.slice(0, 70));   // up to t = 3.45 s: Φ_s ≥ 0.83
        return {full: jmak.fit(t, v), early};
    }""")
    assert got["full"]["k"] == pytest.approx(0.4, rel=2e-3)
    assert got["full"]["t0"] == pytest.approx(3.0, abs=0.01)
    assert "not decayed" in got["early"]["reason"]


def test_bench_run_from_the_form_streams_gamma_and_takes_by_eye_marks(service, page):
    page.goto(f"{service}/web/quench.html")
    page.evaluate(f"localStorage.setItem('shakelab.token', {json.dumps(TOKEN)})")
    _fill_quench(page, "bench", BENCH_RUN)
    page.click("#start")
    page.wait_for_url("**/web/run.html?id=*")
    run_id = int(page.url.rsplit("=", 1)[1])
    page.wait_for_selector('[data-status="running"]', timeout=30_000)
    page.wait_for_function("+(document.querySelector('[data-plot=\"gamma\"]')?.dataset.points || 0) > 0")
    page.click('[data-role="mark-escaped"]')  # while the bench runs: the current time of the run
    page.wait_for_function("document.querySelector('[data-role=\"marks-state\"]')?.textContent"
                           ".startsWith('cube_escaped marked')")
    page.fill('[data-role="note-text"]', "cube 17 hopped onto its neighbour")
    page.click('[data-role="mark-note"]')
    page.wait_for_function("document.querySelector('[data-role=\"marks-state\"]')?.textContent.startsWith('note')")
    seen = _watch(page, drop_when="gamma")
    assert seen[-1]["status"] == "completed", seen[-5:]
    live = [s for s in seen if s["status"] == "running"]
    assert len({s["gamma"] for s in live if s["gamma"] > 0}) >= 2, f"Γ did not arrive live: {live[-5:]}"
    page.wait_for_function("document.querySelector('[data-role=\"live\"]')?.textContent === 'ended'")
    page.wait_for_timeout(600)
    stored = _api(service, "GET", f"/api/runs/{run_id}/series/gamma").json()
    assert page.evaluate("window.shakelabViews[0].series.gamma.t") == pytest.approx(stored["t"])
    events = _api(service, "GET", f"/api/runs/{run_id}/events").json()["items"]
    marks = [e for e in events if e["kind"] in ("cube_escaped", "note")]
    assert [e["kind"] for e in marks] == ["cube_escaped", "note"]
    assert -BENCH_PREP_S <= marks[0]["t_s"] <= BENCH_DURATION_S
    assert marks[1]["detail"]["text"] == "cube 17 hopped onto its neighbour"
    names = page.evaluate("document.querySelector('[data-plot=\"n_c\"]').data.map((tr) => tr.name)")
    assert "escape events (1)" in names
    assert "cube 17 hopped" in page.text_content('[data-role="events"] tr[data-kind="note"]')
    # the video-driven panels: the simulated camera's Φ_s and the frame with its detections drawn
    assert page.evaluate("window.shakelabViews[0].series.phi_s.t.length") > 0
    page.wait_for_selector('[data-role="camera"]:not([hidden])', timeout=10_000)
    assert page.evaluate("document.querySelector('[data-role=\"camera\"]').naturalWidth") == 640
    _shot(page, "run-bench-completed")


def test_live_series_keep_each_sample_once_and_thin_without_losing_extremes(service, page):
    page.goto(f"{service}/web/run.html")
    got = page.evaluate("""() => {
        const s = new liveSeries.SeriesStore();
        const first = s.add([0, 1, 2], [5, 6, 7], null);
        const replay = s.add([1, 2, 3, 4], [6, 7, 8, 9], [0.1, 0.1, 0.1, 0.1]);   // overlaps, then new
        const n = 100000, t = [], v = [];
        for (let i = 0; i < n; i++) { t.push(i * 1e-3); v.push(Math.sin(i * 1e-3)); }
        v[54321] = 40; v[77777] = -40;                       // single-sample spikes
        v[12345] = null;                                     // a missing sample: inside a slice
        const all = liveSeries.decimate(t, v, null);
        const win = liveSeries.decimate(t, v, [50, 51]);     // 1000 samples: drawn as they are
        const ys = all.y.filter((y) => y !== null);
        const sig = t.map((x) => 2 * x);                     // picked along: σ = 2 t
        const withSigma = liveSeries.decimate(t, v, null, sig);
        const sigmaAligned = withSigma.e.every((e, i) => e === 2 * withSigma.x[i]);
        for (let i = 30000; i < 31000; i++) v[i] = null;       // a hole longer than a slice
        const holed = liveSeries.decimate(t, v, null);
        return {first, replay, t: s.t, sigma: s.sigma, n: all.x.length, max: Math.max(...ys),
                min: Math.min(...ys), sorted: all.x.every((x, i) => i === 0 || x > all.x[i - 1]),
                spikeAt: all.x[all.y.indexOf(40)], win0: win.x[0], win1: win.x[win.x.length - 1],
                winN: win.x.length, buckets: liveSeries.DRAW_BUCKETS, gaps: all.y.includes(null),
                holeGaps: holed.y.includes(null), sigmaAligned};
    }""")
    assert (got["first"], got["replay"]) == (3, 2)
    assert got["t"] == [0, 1, 2, 3, 4]
    assert got["sigma"] == [None, None, None, 0.1, 0.1]
    assert got["n"] <= 2 * got["buckets"]
    assert (got["max"], got["min"]) == (40, -40)
    assert got["spikeAt"] == pytest.approx(54.321)
    assert got["sorted"]
    # the window keeps one sample either side so the line runs to the plot's edges
    assert got["win0"] == pytest.approx(49.999) and got["win1"] == pytest.approx(51.0)
    assert got["winN"] == 1002
    assert not got["gaps"] and got["holeGaps"]
    assert got["sigmaAligned"]


def test_top_view_is_not_painted_over_by_an_older_frame_whose_reply_comes_last(service, page):
    """Frames arrive while the page fetches the one before: when the older frame's reply comes last
    (concurrent requests finish in any order), the top view must still show the newest frame. Made
    deterministic here: the page first learns of all frames but the last, the reply for that one is
    held back 1.5 s, and the last frame comes by the stream meanwhile."""
    reply = _api(service, "POST", "/api/runs", json={"kind": "twin", "gamma_f": 3.6, "duration": 0.2,
                                                      "lattice": 2})
    assert reply.status_code == 201, reply.text
    run_id = reply.json()["id"]
    deadline = time.monotonic() + COLD_START_S
    while _api(service, "GET", f"/api/runs/{run_id}").json()["status"] in ("queued", "running"):
        assert time.monotonic() < deadline, "the twin run did not end"
        time.sleep(0.2)
    frames = _api(service, "GET", f"/api/runs/{run_id}/frames").json()["items"]
    assert len(frames) >= 3
    older, newest = frames[-2]["k"], frames[-1]["k"]

    def list_without_the_newest(route):
        route.fulfill(json={"items": frames[:-1]})

    def hold_back_the_older(route):
        time.sleep(1.5)
        route.continue_()

    page.route(f"**/api/runs/{run_id}/frames", list_without_the_newest)
    page.route(f"**/api/runs/{run_id}/frames/{older}", hold_back_the_older)
    page.goto(f"{service}/web/run.html?id={run_id}")
    # both replies have come and been handled (a frame enters the page's cache when its reply does)
    page.wait_for_function(f"window.shakelabViews && window.shakelabViews[0]"
                           f" && window.shakelabViews[0].frameCache.has({older})"
                           f" && window.shakelabViews[0].frameCache.has({newest})", timeout=60_000)
    page.wait_for_timeout(100)
    assert page.get_attribute('[data-role="top"]', "data-frame") == str(newest)
    assert f"frame {newest}," in page.text_content('[data-role="top-t"]')


def test_paired_run_shows_bench_and_twin_side_by_side_on_shared_time_axes(service, page):
    reply = _api(service, "POST", "/api/runs", json=PAIRED_RUN)
    assert reply.status_code == 201, reply.text
    bench_id = reply.json()["id"]
    twin_id = reply.json()["linked_run_id"]
    page.goto(f"{service}/web/run.html?id={twin_id}")  # either half opens the pair
    page.wait_for_selector('[data-side="twin"][data-status]')
    assert page.text_content('[data-side="bench"] .run-id') == str(bench_id)
    assert page.text_content('[data-side="twin"] .run-id') == str(twin_id)
    page.wait_for_function("[...document.querySelectorAll('[data-role=\"live\"]')]"
                           ".every((e) => e.textContent === 'ended')", timeout=COLD_START_S * 1000)
    statuses = [_api(service, "GET", f"/api/runs/{i}").json()["status"] for i in (bench_id, twin_id)]
    assert statuses == ["completed", "completed"]
    assert page.evaluate("+document.querySelector('[data-side=\"bench\"] [data-plot=\"gamma\"]')"
                         ".dataset.points") > 0
    assert page.evaluate("+document.querySelector('[data-side=\"twin\"] [data-plot=\"phi_s\"]')"
                         ".dataset.points") > 0
    # one time window for both: it spans the preparation, and zooming the bench's Γ(t) zooms the twin's
    ranges = page.evaluate("""() => [...document.querySelectorAll('[data-plot="gamma"], [data-plot="phi_s"]')]
        .map((d) => d.layout.xaxis.range)""")
    assert all(r == pytest.approx([-PAIRED_RUN["prep_s"], PAIRED_RUN["duration"]]) for r in ranges), ranges
    page.evaluate("""() => Plotly.relayout(document.querySelector('[data-side="bench"] [data-plot="gamma"]'),
        {'xaxis.range': [0.5, 2.0]})""")
    page.wait_for_function("""() => [...document.querySelectorAll('[data-side="twin"] [data-plot]')]
        .filter((d) => d.dataset.plot !== 'rdf').every((d) => d.layout.xaxis.range[0] === 0.5)""")
    _shot(page, "run-paired")


def test_bench_waiting_for_the_operator_shows_the_instruction_and_takes_the_answer(tmp_path, page):
    # the service as the operator (SHAKELAB_OPERATOR=service): the simulated bench asks, as a real
    # bench with manual generators does
    with _running_service(tmp_path, SHAKELAB_OPERATOR="service") as base:
        reply = httpx.post(f"{base}/api/runs", json={"kind": "bench", "gamma_f": 3.4, "prep_s": 1.0,
                                                     "duration": 2.0},
                           headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10)
        assert reply.status_code == 201, reply.text
        run_id = reply.json()["id"]
        page.goto(f"{base}/web/run.html?id={run_id}")
        page.evaluate(f"localStorage.setItem('shakelab.token', {json.dumps(TOKEN)})")
        banner = page.locator('[data-role="operator"]')
        banner.wait_for(state="visible", timeout=30_000)
        asked = page.text_content('[data-role="operator-text"]')
        stored = httpx.get(f"{base}/api/runs/{run_id}", timeout=10).json()["progress"]["awaiting_operator"]
        assert asked == stored and asked.startswith("Set generator")
        _shot(page, "run-bench-awaiting-operator")
        page.click('[data-role="operator-ok"]')
        answers = []
        deadline = time.monotonic() + 15
        while not answers and time.monotonic() < deadline:
            events = httpx.get(f"{base}/api/runs/{run_id}/events", timeout=10).json()["items"]
            answers = [e["detail"] for e in events if e["kind"] == "operator_answered"]
            time.sleep(0.2)
        assert answers and answers[0]["ok"] is True and answers[0]["text"] == asked
        assert page.text_content('[data-role="operator-error"]') == ""
        httpx.post(f"{base}/api/runs/{run_id}/abort", headers={"Authorization": f"Bearer {TOKEN}"},
                   timeout=30)


def test_page_reconnects_after_the_service_restarts_and_misses_nothing(tmp_path, page):
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    port = _free_port()
    with _running_service(tmp_path, port) as base:
        reply = httpx.post(f"{base}/api/runs", json=LONG_RUN, headers={"Authorization": f"Bearer {TOKEN}"},
                           timeout=10)
        assert reply.status_code == 201, reply.text
        run_id = reply.json()["id"]
        page.goto(f"{base}/web/run.html?id={run_id}")
        page.wait_for_function("+(document.querySelector('[data-plot=\"phi_s\"]')?.dataset.points || 0) > 0",
                               timeout=COLD_START_S * 1000)
    # the service is gone (its active run is marked interrupted on the way down)
    page.wait_for_function("document.querySelector('[data-role=\"live\"]')?.textContent === 'reconnecting'")
    with _running_service(tmp_path, port) as base:
        page.wait_for_function("document.querySelector('[data-role=\"live\"]')?.textContent === 'ended'",
                               timeout=30_000)
        run = httpx.get(f"{base}/api/runs/{run_id}", timeout=10).json()
        assert run["status"] == "interrupted"  # marked on the way down (or at the next start)
        assert page.get_attribute('[data-status]', "data-status") == run["status"]
        page.wait_for_timeout(600)
        stored = httpx.get(f"{base}/api/runs/{run_id}/series/phi_s", timeout=10).json()["t"]
        assert page.evaluate("window.shakelabViews[0].series.phi_s.t") == pytest.approx(stored)
        # the top view shows the last frame, fetched again if the outage interrupted its fetch
        last_k = httpx.get(f"{base}/api/runs/{run_id}/frames", timeout=10).json()["items"][-1]["k"]
        try:
            page.wait_for_function(
                f"document.querySelector('[data-role=\"top\"]')?.dataset.frame === '{last_k}'",
                timeout=10_000)
        except PlaywrightTimeout:
            shown = page.evaluate("""() => ['top', 'top-t', 'top-legend'].map((r) => {
                const e = document.querySelector(`[data-role="${r}"]`);
                return e.dataset.frame ?? e.textContent; })""")
            pytest.fail(f"the top view shows {shown}, not the last frame {last_k}:\n"
                        f"{(tmp_path / 'service.log').read_text()[-3000:]}")
        _shot(page, "run-after-service-restart")


def _sweep_state(service, name: str) -> dict:
    return _api(service, "GET", f"/api/sweeps/{name}").json()


def test_sweeps_page_starts_follows_stops_and_resumes_a_sweep(service, page):
    page.goto(f"{service}/web/sweeps.html")
    page.evaluate(f"localStorage.setItem('shakelab.token', {json.dumps(TOKEN)})")
    page.click("#new-sweep summary")
    # what the page refuses itself, and what the service refuses, each next to its field
    page.fill('#sweep-form [name="gamma_f"]', "4:3:0.1")
    page.fill('#sweep-form [name="materials"]', "k_n")
    page.click("#start-sweep")
    assert "name=number" in page.inner_text('#sweep-form [data-error-for="materials"]')
    page.fill('#sweep-form [name="materials"]', "")
    page.click("#start-sweep")
    gamma_err = page.locator('#sweep-form [data-error-for="gamma_f"]')
    page.wait_for_function("(el) => el.textContent !== ''", arg=gamma_err.element_handle())
    assert "stop must not be below start" in gamma_err.inner_text()
    assert page.inner_text('#sweep-form [data-error-for="lattice"]') == ""
    assert _api(service, "GET", "/api/sweeps").json()["items"] == []  # nothing was planned

    # one short sweep from the form (2 × 2 cubes for 0.1 s), one through the API that runs until it is
    # stopped; one worker each, so the long sweep's second run waits queued behind its first
    for name, value in {"gamma_f": "4.2", "realizations": "1", "lattice": "2", "duration": "0.1",
                        "margin": "0.5", "workers": "1", "name": "page-short"}.items():
        page.fill(f'#sweep-form [name="{name}"]', value)
    page.click("#start-sweep")
    page.wait_for_url("**/web/sweeps.html?name=page-short")
    long = {"gamma_f": [3.6, 4.0], "realizations": 1, "lattice": 2, "duration": 1800.0, "workers": 1,
            "name": "page-long", "materials": {"friction_cube": 0.235}}
    reply = _api(service, "POST", "/api/sweeps", json=long)
    assert reply.status_code == 202, reply.text
    try:
        deadline = time.monotonic() + COLD_START_S
        while time.monotonic() < deadline:  # its process ends a moment after its run, with its Dask cluster
            state = _sweep_state(service, "page-short")
            if state["counts"] == {"completed": 1} and not state["running"]:
                break
            time.sleep(0.5)
        assert state["spec"]["lattice"] == 2 and state["spec"]["duration_s"] == 0.1
        assert state["spec"]["margin"] == 0.5

        short_row = page.locator('tr[data-sweep="page-short"]')
        page.wait_for_function(  # the list is redrawn at each poll: look the row up each time
            """() => document.querySelector('tr[data-sweep="page-short"]')
                ?.textContent.includes('completed 1')""")
        assert "1 of 1" in short_row.inner_text()
        long_row = page.locator('tr[data-sweep="page-long"]')
        assert "3.6, 4" in long_row.inner_text() and "friction_cube 0.235" in long_row.inner_text()

        page.click('a[data-choose="page-short"]')
        page.wait_for_function("document.querySelector('[data-role=\"name\"]').textContent === 'page-short'")
        assert page.url.endswith("?name=page-short")
        page.wait_for_selector('#sweep-runs tr[data-status="completed"]')
        assert page.inner_text('[data-role="done-text"]').startswith("1 of 1 runs completed")
        assert "box slack λ / d 0.5" in page.inner_text('[data-role="spec"]')
        assert page.inner_text("#sweep-runs td.tau").startswith("not melted by")
        assert page.locator('[data-role="resume"]').is_hidden()
        # the sweep's process holds its runs' claim a moment after they end: the page's next poll hides Stop
        page.wait_for_selector('[data-role="stop"]', state="hidden")

        # the melting-time page narrowed to that sweep draws its one run, not the others in the store
        short_run = state["runs"][0]["run_id"]
        link = page.get_attribute('[data-role="melting-link"]', "href")
        assert link == "/web/melting.html?sweep=page-short"
        melting = page.context.new_page()
        melting.goto(f"{service}{link}")
        melting.wait_for_function("document.body.dataset.points === '1'")
        assert melting.eval_on_selector('[name="sweep"]', "el => el.value") == "page-short"
        assert "friction_cube 0.235" in melting.inner_text('[name="sweep"] option[value="page-long"]')
        shown = melting.evaluate("""() => document.getElementById('plot-linear').data
            .flatMap((tr) => tr.customdata || [])""")
        assert shown == [short_run]
        runs = _api(service, "GET", "/api/runs", params={"limit": 500}).json()["items"]
        finished = [r for r in runs if r["status"] in ("completed", "aborted", "interrupted")
                    or r["tau_m"]["value_s"] is not None]
        melting.select_option('[name="sweep"]', "")  # every finished run: this sweep's and other tests'
        melting.wait_for_function(f"""() => !location.search.includes('sweep=')
            && document.body.dataset.points === '{len(finished)}'""")
        # compared with the sweep: its run is drawn a second time, in the compared set's traces
        melting.select_option('[name="compare"]', "page-short")
        melting.wait_for_function("document.body.dataset.comparePoints === '1'")
        compared = melting.evaluate("""() => document.getElementById('plot-linear').data
            .filter((tr) => tr.name.startsWith('page-short: ')).flatMap((tr) => tr.customdata || [])""")
        assert compared == [short_run]
        assert melting.locator('#fit-summary [data-set="page-short"]').count() == 1
        _shot(melting, "melting-time-compared")
        melting.close()

        # the long sweep: its first run goes, with how far it has got and its newest Φ_s and N_c
        page.click('a[data-choose="page-long"]')
        first = page.locator('#sweep-runs tr[data-status="running"]')
        first.wait_for(timeout=COLD_START_S * 1000)
        page.wait_for_function("""() => {
            const row = document.querySelector('#sweep-runs tr[data-status="running"]');
            return row && row.querySelector('[data-role="phi"]').textContent.includes(' at ')
                && row.querySelector('progress') !== null;
        }""", timeout=COLD_START_S * 1000)
        assert page.locator('#sweep-runs tr[data-status="queued"]').count() == 1
        assert "0 of 2 runs completed · running here" in page.inner_text('[data-role="done-text"]')
        _shot(page, "sweeps-running")

        page.click('[data-role="stop"]')
        page.wait_for_selector('#sweep[data-running="false"]', timeout=120_000)
        state = _sweep_state(service, "page-long")
        assert not state["running"] and state["counts"].get("running", 0) == 0, state["counts"]
        assert "interrupted" in state["counts"], state["counts"]
        page.wait_for_selector('#sweep-runs tr[data-status="interrupted"]')
        resume = page.locator('[data-role="resume"]')
        resume.wait_for()
        assert page.locator('[data-role="stop"]').is_hidden()
        _shot(page, "sweeps-stopped")

        resume.click()
        page.wait_for_selector('#sweep[data-running="true"]', timeout=30_000)
        page.wait_for_selector('#sweep-runs tr[data-status="running"]', timeout=COLD_START_S * 1000)
    finally:  # the sweep's process outlives the service (its own session): never leave it running
        stopped = _api(service, "POST", "/api/sweeps/page-long/stop", timeout=120).json()
    assert not stopped["running"]


def test_sweeps_page_stops_a_sweep_started_from_a_terminal(tmp_path, page):
    """`shakelab sweep` run from a terminal on the service's data folder: the page names its process
    and its Stop reaches it (SIGTERM through the pid in the run's lock), leaving the run interrupted."""
    env = dict(os.environ, SHAKELAB_DATA_DIR=str(tmp_path), SHAKELAB_DATABASE_URL="")
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))
    with _running_service(tmp_path) as base, open(tmp_path / "terminal.log", "w") as log:
        terminal = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "sweep", "--gamma-f", "4.0", "--realizations", "1",
             "--lattice", "2", "--duration", "1800", "--workers", "1", "--no-progress", "--name", "terminal"],
            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            page.goto(f"{base}/web/sweeps.html?name=terminal")
            page.evaluate(f"localStorage.setItem('shakelab.token', {json.dumps(TOKEN)})")
            page.wait_for_selector('#sweep-runs tr[data-status="running"]', timeout=COLD_START_S * 1000)
            page.wait_for_function(f"""() => document.querySelector('[data-role="done-text"]').textContent
                .includes('running in process {terminal.pid}, started elsewhere')""")
            listed = page.inner_text('tr[data-sweep="terminal"]')
            assert f"process {terminal.pid}, started elsewhere" in listed
            assert page.locator('[data-role="resume"]').is_hidden()
            _shot(page, "sweeps-started-elsewhere")
            page.click('[data-role="stop"]')
            assert terminal.wait(timeout=120) == 130, "the sweep's own stop: SIGTERM, checkpoint, exit 130"
            page.wait_for_selector('#sweep-runs tr[data-status="interrupted"]', timeout=30_000)
            page.locator('[data-role="resume"]').wait_for()
            assert page.locator('[data-role="stop"]').is_hidden()
            stopped = _sweep_state(base, "terminal")
            assert stopped["held_by"] == []
        finally:
            if terminal.poll() is None:
                terminal.kill()
                terminal.wait(timeout=10)

    # a second service on another data folder gathers that stopped run from the page, to resume it there
    other = tmp_path / "other"
    other.mkdir()
    with _running_service(other) as base:
        page.goto(f"{base}/web/sweeps.html")
        page.evaluate(f"localStorage.setItem('shakelab.token', {json.dumps(TOKEN)})")
        page.click("#import-sweep summary")
        page.fill('#import-form [name="name"]', "terminal")
        page.fill('#import-form [name="source"]', str(tmp_path / "nowhere"))
        page.click("#import-runs")
        refused = page.locator("#import-form-error")
        page.wait_for_function("(el) => el.textContent !== ''", arg=refused.element_handle())
        assert "no shakelab.db there" in refused.inner_text()
        assert _api(base, "GET", "/api/sweeps").json()["items"] == []
        page.fill('#import-form [name="source"]', str(tmp_path))
        page.click("#import-runs")
        page.wait_for_url("**/web/sweeps.html?name=terminal")
        assert page.inner_text("#import-result li:first-child") == f"1 of 1 runs imported from {tmp_path}"
        page.wait_for_selector('#sweep-runs tr[data-status="interrupted"]')
        page.locator('[data-role="resume"]').wait_for()
        imported = _sweep_state(base, "terminal")["runs"]
        assert [(r["status"], r["seed"], r["progress"]) for r in imported] == [
            ("interrupted", r["seed"], r["progress"]) for r in stopped["runs"]]
        _shot(page, "sweeps-imported")


def test_api_pages_render_with_every_other_host_unreachable(service, page):
    """/docs (Swagger UI) and /redoc draw the API with nothing but the service to load from."""
    elsewhere: list[str] = []
    local = service.rstrip("/")

    def only_the_service(route):
        if route.request.url.startswith(local) or route.request.url.startswith("data:"):
            route.continue_()
        else:
            elsewhere.append(route.request.url)
            route.abort()

    page.route("**/*", only_the_service)
    page.goto(f"{service}/docs")
    page.wait_for_selector(".swagger-ui .opblock", timeout=30_000)
    assert page.locator(".swagger-ui .opblock").count() > 10
    assert page.locator(".swagger-ui .opblock-summary-path", has_text="/api/runs").count() > 0
    _shot(page, "api-docs-offline")
    page.goto(f"{service}/redoc")
    page.wait_for_selector("redoc h1, .api-content h1", timeout=30_000)
    assert "shakelab" in page.inner_text(".api-content")
    _shot(page, "api-redoc-offline")
    assert elsewhere == [], f"the API pages asked other hosts: {elsewhere}"
