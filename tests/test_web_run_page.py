"""The run page on stored (completed) runs, in headless Chromium against the real service, so no twin
runs: the contact materials a twin ran with, shown only when they are not the defaults, and the clock
the by-eye marks take their time from."""

from __future__ import annotations

import pytest
from test_web_dashboards import _running_service

pytestmark = pytest.mark.browser


PAGE_TIMEOUT_MS = 60_000


def _stored_runs(data) -> list[int]:
    from server.database import make_engine, migrate
    from server.store import Store

    engine = make_engine(f"sqlite:///{data / 'shakelab.db'}")
    migrate(engine)
    row = dict(kind="twin", role="twin", status="completed", gamma0=1.68, gamma_f=3.5, f0_hz=125.0,
               f_hz=60.0, prep_s=0.0, duration=0.05, lattice=4, model="spherocube", preset="standard",
               seed=0, protocol={"segments": []})
    runs = Store(engine).create_runs([dict(row, materials={"shared_contacts": True, "friction_wall": 0.3}),
                                      row])
    engine.dispose()
    return [r.id for r in runs]


def test_run_page_shows_a_twins_materials_when_not_the_defaults(tmp_path, page):
    with_materials, plain = _stored_runs(tmp_path)
    with _running_service(tmp_path) as base:
        page.goto(f"{base}/web/run.html?id={with_materials}")
        page.wait_for_selector('[data-status="completed"]')
        params = page.locator('[data-role="params"]').first.inner_text()
        assert "materials: shared_contacts true, friction_wall 0.3" in params
        page.goto(f"{base}/web/run.html?id={plain}")
        page.wait_for_selector('[data-status="completed"]')
        params = page.locator('[data-role="params"]').first.inner_text()
        assert "seed: 0" in params and "materials" not in params


def test_the_run_clock_waits_at_the_quench_while_the_bench_switches(tmp_path, page):
    """The page's clock for by-eye marks advances the last progress report by the wall clock. From a
    report in the preparation it stops at the quench (t = 0): the bench's own clock waits there while
    its relay switches, and a 'melted' mark extrapolated past it would fall before the real quench."""
    run_id, _ = _stored_runs(tmp_path)
    with _running_service(tmp_path) as base:
        page.goto(f"{base}/web/run.html?id={run_id}")
        page.wait_for_selector('[data-status="completed"]')
        times = page.evaluate("""() => {
            const view = window.shakelabViews[0];
            view.run.status = "running";  // as a live run's page holds it
            view.clock = {t_s: -0.2, at: performance.now() - 5000, rtf: 1};  // 5 s since a prep report
            const during = view.now();
            view.clock = {t_s: 1.0, at: performance.now() - 5000, rtf: 1};  // 5 s since a quench report
            return [during, view.now()];
        }""")
        assert times[0] == 0.0, times
        assert 5.9 < times[1] < 6.5, times
