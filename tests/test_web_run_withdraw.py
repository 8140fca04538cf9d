"""The run page withdraws an operator's marks: in headless Chromium against the real service (simulated
bench, a fresh data folder), as tests/test_web_dashboards.py drives it.

A live bench run takes two escape marks and a melted mark from the page's buttons; one escape is
withdrawn from the page (two clicks), the melted mark through the API (the page learns it from its
stream), and a mark withdrawn behind the page's back is refused with the service's 409, shown in the
page's error place. The events list and the plots' data (Plotly's own traces and shapes) are read back.
"""

from __future__ import annotations

import json

import httpx
import pytest
from test_web_dashboards import ARTIFACTS, TOKEN, _running_service

pytestmark = pytest.mark.browser

# A bench quench long enough to stay live through the test on a loaded machine (it is aborted at the
# end); Γ_f low, so the simulated camera has little to record besides the test's marks
RUN = {"kind": "bench", "gamma_f": 1.5, "prep_s": 1.0, "duration": 600.0}
WAIT_MS = 60_000  # the page's reactions on a busy 2-core machine
PAGE_TIMEOUT_MS = WAIT_MS
PAGE_VIEWPORT = {"width": 1400, "height": 1200}

ESCAPE_XS = """() => {
    const tr = document.querySelector('[data-plot="n_c"]').data
        .find((t) => (t.name || '').startsWith('escape events'));
    return tr ? tr.x : [];
}"""
MARK_BUTTONS = "[data-role=\"events\"] tr[data-kind=\"cube_escaped\"] button[data-withdraw]"
LINE_XS = """(name) => (document.querySelector(`[data-plot="${name}"]`).layout.shapes || [])
    .filter((s) => s.type === 'line' && s.xref === 'x' && s.x0 !== 0).map((s) => s.x0)"""




def _api(base, method, path, token=TOKEN, **kw):
    return httpx.request(method, f"{base}{path}", headers={"Authorization": f"Bearer {token}"},
                         timeout=30, **kw)


def _marks(base, run_id):
    items = _api(base, "GET", f"/api/runs/{run_id}/events").json()["items"]
    return [e for e in items if e["source"] == "operator" and e["kind"] in ("cube_escaped", "melted")]


def _page_state(pg) -> str:
    """What the page shows, for a failure's message: its head, marks line, error place and events."""
    try:
        return pg.evaluate("""() => JSON.stringify({
            status: document.querySelector('[data-status]')?.dataset.status,
            live: document.querySelector('[data-role="live"]')?.textContent,
            tau: document.querySelector('[data-role="tau"]')?.textContent,
            escaped: document.querySelector('[data-role="escaped"]')?.textContent,
            marks: document.querySelector('[data-role="marks-state"]')?.textContent,
            error: document.querySelector('[data-role="error"]')?.textContent,
            events: [...document.querySelectorAll('[data-role="events"] tr')].map((tr) => tr.innerText),
        })""")
    except Exception as exc:  # noqa: BLE001 - the page may be gone
        return f"(page not readable: {exc})"


def _row(seq):
    return f'[data-role="events"] tr[data-seq="{seq}"]'


def test_run_page_withdraws_marks_and_no_longer_draws_them(tmp_path, page):
    with _running_service(tmp_path) as base:
        reply = _api(base, "POST", "/api/runs", json=RUN)
        assert reply.status_code == 201, reply.text
        run_id = reply.json()["id"]
        try:
            _withdraw_on_the_page(base, run_id, page)
        except Exception as exc:
            raise AssertionError(f"{exc}\npage: {_page_state(page)}\nservice: "
                                 f"{_api(base, 'GET', f'/api/runs/{run_id}/events').text[-3000:]}") from exc
        finally:
            _api(base, "POST", f"/api/runs/{run_id}/abort")


def _withdraw_on_the_page(base, run_id, page):
    """The test's steps on live bench run ``run_id``, its page opened in ``page``."""
    page.goto(f"{base}/web/run.html?id={run_id}")
    page.evaluate(f"localStorage.setItem('shakelab.token', {json.dumps(TOKEN)})")
    page.wait_for_selector('[data-status="running"]')
    # past the quench by the service's own report, so that a melted mark is taken (the page's clock,
    # extrapolated from the last report, runs on while the bench pauses to switch its relay)
    page.wait_for_function("(window.shakelabViews?.[0]?.run.progress?.t_s ?? -1) > 0.2")
    no_tau = page.text_content('[data-role="tau"]')  # the head's τ_m before any melted mark
    for n in (1, 2):
        page.click('[data-role="mark-escaped"]')
        page.wait_for_function(f"(n) => document.querySelectorAll('{MARK_BUTTONS}').length === n",
                               arg=n)
    page.click('[data-role="mark-melted"]')
    page.wait_for_function("document.querySelector('[data-role=\"marks-state\"]')?.textContent"
                           ".startsWith('melted marked')")
    marks = _marks(base, run_id)
    esc1, esc2 = (e for e in marks if e["kind"] == "cube_escaped")
    melt = next(e for e in marks if e["kind"] == "melted")
    before = _api(base, "GET", f"/api/runs/{run_id}").json()
    assert before["tau_m"]["value_s"] == pytest.approx(melt["t_s"])
    page.wait_for_function("(t) => document.querySelector('[data-role=\"tau\"]').textContent !== t",
                           arg=no_tau)
    # drawn: both escapes on N_c(t), the melted mark's line on the plots
    page.wait_for_function(f"() => ({ESCAPE_XS})().length >= 2 && ({LINE_XS})('n_c').length >= 1")
    xs = page.evaluate(ESCAPE_XS)
    assert esc1["t_s"] in xs and esc2["t_s"] in xs
    assert melt["t_s"] in page.evaluate(LINE_XS, "n_c")
    # only an operator's marks have the control
    assert page.locator('[data-role="events"] button[data-withdraw]').count() == 3

    # withdraw the first escape from the page (the events list opened): the first click only asks
    page.locator('[data-role="events-card"] summary').click()
    button = page.locator(f"{_row(esc1['seq'])} button[data-withdraw]")
    button.click()
    assert button.text_content() == "click again to withdraw"
    assert not [e for e in _api(base, "GET", f"/api/runs/{run_id}/events").json()["items"]
                if e["kind"] == "withdrawn"]
    button.click()
    page.wait_for_selector(f"{_row(esc1['seq'])}.withdrawn")
    assert page.text_content(f"{_row(esc1['seq'])} td:last-child").strip() == "withdrawn"
    page.wait_for_function(f"() => ({ESCAPE_XS})().length === 1")
    assert page.evaluate(ESCAPE_XS) == [esc2["t_s"]]
    record = [e for e in _api(base, "GET", f"/api/runs/{run_id}/events").json()["items"]
              if e["kind"] == "withdrawn"]
    assert [r["detail"]["seq"] for r in record] == [esc1["seq"]]
    assert page.locator(_row(record[0]["seq"])).count() == 1  # the record is listed too
    after = _api(base, "GET", f"/api/runs/{run_id}").json()
    assert after["n_escaped"] == before["n_escaped"] - 1
    assert page.text_content('[data-role="error"]') == ""

    # the melted mark withdrawn elsewhere: the page hears it from its stream
    took = _api(base, "POST", f"/api/runs/{run_id}/events/{melt['seq']}/withdraw",
                json={"reason": "it was a shadow"})
    assert took.status_code == 201, took.text
    page.wait_for_selector(f"{_row(melt['seq'])}.withdrawn")
    assert "it was a shadow" in page.text_content(f"{_row(melt['seq'])} td:last-child")
    for plot in ("gamma", "phi_s", "n_c"):
        page.wait_for_function(f"() => !({LINE_XS})('{plot}').includes({melt['t_s']!r})")
    now = _api(base, "GET", f"/api/runs/{run_id}").json()
    assert now["tau_m"]["value_s"] is None
    # the head follows: τ_m as before the mark, the escapes as the service counts them
    page.wait_for_function("(t) => document.querySelector('[data-role=\"tau\"]').textContent === t",
                           arg=no_tau)
    assert page.text_content('[data-role="escaped"]') == str(now["n_escaped"])
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "run-marks-withdrawn.png"), full_page=True)

    # a mark withdrawn behind the page's back (its stream stopped): the service's 409, as it says it
    page.evaluate("window.shakelabViews[0].stream.stop()")
    gone = _api(base, "POST", f"/api/runs/{run_id}/events/{esc2['seq']}/withdraw")
    assert gone.status_code == 201, gone.text
    again = _api(base, "POST", f"/api/runs/{run_id}/events/{esc2['seq']}/withdraw")
    assert again.status_code == 409
    button = page.locator(f"{_row(esc2['seq'])} button[data-withdraw]")
    button.click()
    button.click()
    page.wait_for_function("document.querySelector('[data-role=\"error\"]').textContent !== ''")
    detail = again.json()["detail"]
    assert page.text_content('[data-role="error"]') == f"withdraw failed: 409: {detail}"
