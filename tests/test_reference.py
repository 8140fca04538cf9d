"""The reference twin runs (twin/reference_runs.sqlite, twin.reference): the dataset, its queries and
analyses against figures computed here from its rows, the import into a store, the CLI and REST."""

import re
import sqlite3
import statistics

import numpy as np
import pytest

from twin import reference

POOL = "e098-kn24k"  # 15 runs of one setting at 30 × 30, every one melted: an uncensored fit


def _rows(sql, *args):
    with sqlite3.connect(f"file:{reference.DATASET}?mode=ro", uri=True) as db:
        return db.execute(sql, args).fetchall()


def test_the_dataset_is_shipped_small_and_opens_read_only():
    assert reference.DATASET.is_file()
    assert reference.DATASET.stat().st_size < 4 * 2**20, "the dataset should stay a few MB"
    with reference.connect() as db, pytest.raises(sqlite3.OperationalError, match="readonly"):
        db.execute("insert into meta values ('x', 'y')")
    with pytest.raises(FileNotFoundError, match="no reference-run dataset"):
        reference.connect("/nonexistent/runs.sqlite")


def test_the_dataset_has_the_schema_the_reader_writes():
    with reference.connect() as db:
        tables = dict(db.execute("select name, sql from sqlite_master where type = 'table'"))
    with sqlite3.connect(":memory:") as fresh:
        fresh.executescript(reference.SCHEMA)
        want = dict(fresh.execute("select name, sql from sqlite_master where type = 'table'"))
    assert tables == want
    meta = dict(_rows("select key, value from meta"))
    assert float(meta["grain_s"]) > 0 and meta["source"].startswith("tools/build_reference_runs.py")


def test_every_run_has_a_setting_a_status_and_a_time_that_fits_it():
    runs = reference.load()
    assert len(runs) == _rows("select count(*) from runs")[0][0] > 300
    assert {r.status for r in runs} <= {"completed", "interrupted", "planned"}
    for r in runs:
        assert r.setting.lattice in (16, 20, 30) and r.setting.f_hz > 0 and r.duration_s > 0
        assert set(r.setting.overrides) <= set(r.setting.materials)
        if r.counted:  # a counted run either melted or bounds τ_m from below, never both
            assert (r.tau_m_s is None) != (r.tau_m_bound_s is None), r
            assert (r.tau_m_s or r.tau_m_bound_s) <= r.duration_s + 1e-9
        else:
            assert r.tau_m_s is None and r.tau_m_bound_s is None
        times = [r.escapes[k] for k in sorted(r.escapes)]
        assert times == sorted(times), f"run {r.id}: τ_{{N_c=k}} must grow with k"


def test_a_pool_is_one_setting_and_an_unknown_pool_names_the_pools():
    pools = reference.pools()
    assert POOL in pools and len(pools) >= 6
    for name, n in pools.items():
        runs = reference.load(name)
        assert len(runs) == n and all(r.counted for r in runs)
        assert len({r.setting.key for r in runs}) == 1, f"pool {name} mixes settings"
    with pytest.raises(KeyError, match=f"the pools are .*{POOL}"):
        reference.load("no-such-pool")


def test_a_setting_is_queried_by_a_prefix_of_its_key():
    run = reference.load(POOL)[0]
    same = reference.load(setting=run.setting.key[:6])
    assert run.id in {r.id for r in same} and {r.setting.key for r in same} == {run.setting.key}
    with pytest.raises(KeyError, match="no setting"):
        reference.load(setting="zzzz")


def test_series_samples_are_read_by_run_and_name():
    (run_id,) = _rows("select run_id from samples where name = 'phi_s' group by run_id limit 1")[0]
    t, phi = reference.samples(run_id, "phi_s")
    assert t.size > 10 and np.all(np.diff(t) > 0) and np.all((phi >= 0) & (phi <= 1))
    t, n_c = reference.samples(run_id, "n_c")
    assert t.size and np.all(np.diff(n_c) >= 0), "N_c counts escapes for good: it never falls"
    with pytest.raises(ValueError, match="'phi_s' and 'n_c'"):
        reference.samples(run_id, "gamma")


def _independent_fit(g, tau):
    """The uncensored log-normal MLE of τ = A (Γ_f − Γ_c)^−ν, written here: for a given Γ_c it is the
    least-squares line of ln τ on ln(Γ_f − Γ_c); Γ_c maximizes the likelihood −n/2 ln(RSS/n)."""
    from scipy.optimize import minimize_scalar

    def line(gc):
        x = np.log(g - gc)
        slope, icpt = np.polyfit(x, np.log(tau), 1)
        return slope, icpt, float(np.sum((np.log(tau) - icpt - slope * x) ** 2))

    best = minimize_scalar(lambda gc: line(gc)[2], bounds=(1.0, g.min() - 1e-6), method="bounded",
                           options={"xatol": 1e-7})
    slope, icpt, _ = line(best.x)
    return best.x, -slope, float(np.exp(icpt))


def test_a_pools_fit_matches_the_fit_computed_here_from_its_rows():
    rows = _rows("select r.gamma_f, r.tau_m_s, r.tau_m_bound_s from runs r "
                 "join pool_runs p on p.run_id = r.id where p.pool = ?", POOL)
    assert rows and all(t is not None and b is None for _, t, b in rows), "the pool's runs all melted"
    g, tau = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
    gamma_c, nu, a = _independent_fit(g, tau)

    row = reference.fit_row(POOL, reference.load(POOL), n_bootstrap=0)
    m = re.match(rf"\| {POOL} \| (\d+) \((\d+)\) \| ([\d.]+) \[[^]]*\], ([\d.]+) \[[^]]*\], ([\d.]+) s", row)
    assert m, row
    assert (int(m[1]), int(m[2])) == (len(rows), 0)
    assert float(m[3]) == pytest.approx(gamma_c, abs=0.006)  # printed to 3 digits
    assert float(m[4]) == pytest.approx(nu, abs=0.06)  # printed to 2 digits
    assert float(m[5]) == pytest.approx(a, rel=0.01)


def test_the_bench_ratio_is_the_median_of_the_rows_over_the_bench_law():
    rows = _rows("select r.gamma_f, r.tau_m_s from runs r join pool_runs p on p.run_id = r.id "
                 "where p.pool = ?", POOL)
    by_g: dict[float, list[float]] = {}
    for g, t in rows:
        by_g.setdefault(g, []).append(t)
    got = reference.bench_ratio_rows(POOL, reference.load(POOL))
    assert len(got) == len(by_g)
    for line, (g, taus) in zip(got, sorted(by_g.items()), strict=True):
        cells = [c.strip() for c in line.strip("|").split("|")]
        median = statistics.median(taus)
        law = 2.5 * (g - 3.225) ** -1.8
        assert float(cells[1]) == g and cells[2] == f"{len(taus)} (0)"
        assert float(cells[3]) == pytest.approx(median, rel=5e-3)
        assert float(cells[5]) == pytest.approx(median / law, abs=0.006)


def test_a_median_with_a_bound_among_its_middle_values_is_a_bound():
    median = reference.censored_median
    assert median([3.0, 1.0, 2.0], [False, False, False]) == (2.0, False)
    assert median([1.0, 2.0, 9.0], [False, False, True]) == (2.0, False)  # the bound above cannot move it
    assert median([1.0, 2.0, 3.0, 9.0], [False, False, True, False]) == (2.5, True)  # upper middle value
    assert median([1.0, 2.0, 3.0, 9.0], [True, False, False, False]) == (2.5, True)  # below: may pass it
    assert median([1.0, 2.0, 3.0, 9.0], [False, False, False, True]) == (2.5, False)
    with pytest.raises(ValueError, match="one censored flag per"):
        median([1.0, 2.0], [False])
    with pytest.raises(ValueError, match="at least one run"):
        median([], [])


def test_the_exponent_through_a_point_of_the_bench_law_is_the_bench_exponent():
    for gamma_f in (3.3, 3.45, 3.9, 4.6):
        assert reference.exponent_through(gamma_f, reference.bench_law_s(gamma_f)) == pytest.approx(1.8)
    assert reference.exponent_through(3.45, 2 * reference.bench_law_s(3.45)) > 1.8  # slower near Γ_c: steeper
    assert reference.bench_law_s(3.225) == float("inf") and reference.exponent_through(3.2, 100.0) is None
    assert reference.exponent_through(4.225, 2.5) is None  # τ = A there for every ν: no exponent to tell


def test_fit_row_refuses_a_delay_that_is_not_a_time():
    with pytest.raises(ValueError, match="allowed 0 ≤ later_s < 1000 s"):
        reference.fit_row(POOL, reference.load(POOL), later_s=-1.0)


def test_the_first_escape_ratio_is_the_median_of_each_runs_two_times():
    runs = [r for r in reference.load() if r.melted and 1 in r.escapes and r.gamma_f > 3.245]
    assert runs
    got = reference.first_escape_rows("all", runs)
    key = (runs[0].gamma_f, runs[0].setting.materials["friction_cube"])
    same = [r for r in runs if (r.gamma_f, r.setting.materials["friction_cube"]) == key]
    line = next(x for x in got if x.startswith(f"| all | {key[0]:g} | {key[1]:g} |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert int(cells[3]) == len(same)
    ratio = statistics.median(r.escapes[1] / r.tau_m_s for r in same)
    assert float(cells[4]) == pytest.approx(ratio, abs=6e-4)


def test_same_seed_pairs_are_matched_by_gamma_and_seed():
    base, changed = reference.load("e099-kn96k"), reference.load("e099-kn96k-mu0235")
    line = reference.same_seed_signs(base, changed)
    shared = {(r.gamma_f, r.seed) for r in base} & {(r.gamma_f, r.seed) for r in changed}
    assert f"{len(shared)} pairs" in line
    assert "none" in reference.same_seed_signs(base, [])


def test_a_decay_to_its_level_settles_where_the_running_mean_enters_the_band():
    t = np.arange(0, 12, 1 / 30)
    # the 1 s running mean of 0.95 e^(−kt) is within 0.05 of 0 from t = ln(19 (1 − e^−k) / k) = 2.49 s
    k = 1.0  # /s
    phi = 0.05 + 0.95 * np.exp(-k * t) + 0.01 * np.random.default_rng(0).standard_normal(t.size)
    level, settle = reference.settling(t, phi)
    assert level == pytest.approx(0.05, abs=0.005)
    assert settle == pytest.approx(np.log(19 * (1 - np.exp(-1))), abs=0.1)
    # a brief return of the crystal after the decay: settled only after it
    back = phi.copy()
    back[(t > 6) & (t < 7)] = 0.5
    assert reference.settling(t, back)[1] > 7.0 - 1.0
    # a layer still melting at the run's end has no level to settle to yet
    assert reference.settling(t, 1.0 - t / 12)[1] is None
    with pytest.raises(ValueError, match="spanning more than 3"):
        reference.settling(t[:60], phi[:60])


def test_the_criterion_at_a_lower_level_fires_later():
    t = np.arange(0, 12, 1 / 30)
    # crosses 0.2 at 2 ln(0.98 / 0.18) = 3.39 s, 0.1 at 2 ln(0.98 / 0.08) = 5.01 s
    phi = 0.02 + 0.98 * np.exp(-t / 2)
    assert reference.first_held(t, phi, 0.2) == pytest.approx(3.39, abs=0.04)
    assert reference.first_held(t, phi, 0.1) == pytest.approx(5.01, abs=0.04)
    assert reference.first_held(t, phi, 0.01) is None  # never that low


def _tiny_dataset(path):
    """A dataset of three runs of one setting, the first with Φ_s(t) kept past its τ_m."""
    st = {"lattice": 30, "margin_d": 0.3, "model": "spherocube", "preset": "standard", "dt_s": 5e-6,
          "f_hz": 60.0, "prep_s": 0.0, "materials": {"friction_cube": 0.47}}
    key = reference.setting_key(st)
    with sqlite3.connect(path) as db:
        db.executescript(reference.SCHEMA)
        db.execute("insert into settings (key, lattice, margin_d, model, preset, dt_s, f_hz, prep_s,"
                   " materials, overrides)"
                   " values (?, 30, 0.3, 'spherocube', 'standard', 5e-6, 60, 0, ?, '{}')",
                   (key, '{"friction_cube": 0.47}'))
        for i, (g, tau, bound, to) in enumerate([(4.2, 1.5, None, 12.0), (3.9, 3.0, None, None),
                                                 (3.3, None, 220.0, None)], start=1):
            db.execute("insert into runs (id, setting, sweep, report, store_run_id, gamma_f, realization,"
                       " seed, duration_s, status, covered_s, counted, tau_m_s, tau_m_bound_s, n_c_end,"
                       " wall_parts,"
                       " series_to_s) values (?, ?, 's', 'r.md', ?, ?, 0, ?, 220, 'completed', 220, 1, ?, ?,"
                       " 10, 1, ?)", (i, key, i, g, 10 + i, tau, bound, to))
            db.execute("insert into pool_runs values ('p', ?)", (i,))
        t = np.arange(0, 12, 1 / 30)
        db.executemany("insert into samples values (1, 'phi_s', ?, ?)",
                       [(float(a), float(0.05 + 0.95 * np.exp(-a))) for a in t])  # settles at 2.49 s


def test_a_run_kept_past_melting_counts_its_settled_time_and_the_others_bounds_at_their_tau_m(tmp_path):
    path = tmp_path / "tiny.sqlite"
    _tiny_dataset(path)
    runs = reference.load("p", path=path)
    g, tau, cens, horizon = reference.settled_points(runs, path)
    assert g.tolist() == [4.2, 3.9, 3.3] and cens.tolist() == [False, True, True]
    assert tau[0] == pytest.approx(2.49, abs=0.1) and tau[1] == 3.0 and tau[2] == 220.0
    assert horizon[1] == 3.0  # watched, for the settled time, only up to where it is known to lie beyond
    (row,) = reference.liquid_tail_rows(runs, path)
    assert row.startswith("| 1 | 4.2 | 0 | 11 | 12.0 | 1.50 |")


def test_common_threshold_pools_groups_with_their_own_time_scales():
    lines = reference.common_threshold_lines({"kn96k": reference.load("e099-kn96k"),
                                              "kn48k": reference.load("e099-kn48k")})
    assert lines[0].startswith("- kn96k alone (17 runs)") and lines[-1].startswith("- pooled (26 runs")
    with pytest.raises(ValueError, match="two or more groups"):
        reference.common_threshold_lines({"one": reference.load(POOL)})


def test_the_report_of_a_pool_lists_every_run_once():
    text = reference.report(POOL, n_bootstrap=0)
    runs = reference.load(POOL)
    table = text.split("## Runs", 1)[1]
    ids = [int(m) for m in re.findall(r"^\| (\d+) \|", table, re.M)]
    assert sorted(ids) == sorted(r.id for r in runs)
    assert f"shakelab reference report {POOL}" in text


# -- the import into a store


@pytest.fixture
def store(tmp_path):
    from server.database import make_engine, migrate
    from server.store import Store

    engine = make_engine(f"sqlite:///{tmp_path / 'shakelab.db'}")
    migrate(engine)
    s = Store(engine, flush_interval_s=0.05)
    yield s
    s.close()


def test_importing_a_pool_twice_into_a_fresh_store_adds_its_runs_once(store):
    from server.reference_import import import_reference, reference_of

    first = import_reference(store, POOL)
    assert len(first) == reference.pools()[POOL] and all(x.imported for x in first)
    again = import_reference(store, POOL)
    assert [x.run_id for x in again] == [x.run_id for x in first] and not any(x.imported for x in again)
    runs, total = store.list_runs(limit=None)
    assert total == len(first)
    by_dataset = {r.id: r for r in reference.load(POOL)}
    for run in runs:
        ref = reference_of(run)
        assert ref is not None and POOL in ref["pools"]
        src = by_dataset[ref["dataset_run"]]
        assert (run.gamma_f, run.tau_m_s, run.status, run.lattice) == (src.gamma_f, src.tau_m_s, src.status,
                                                                      src.setting.lattice)


def test_the_fits_leave_reference_runs_out_unless_asked(store):
    from server.reference_import import import_reference
    from server.routes.fits import melting_points

    store.create_runs([dict(kind="twin", role="twin", status="completed", gamma0=1.68, gamma_f=3.5,
                            f0_hz=60.0, f_hz=60.0, prep_s=0.0, duration=5.0, lattice=4, model="spherocube",
                            preset="standard", seed=0, tau_m_s=3.0, protocol={"segments": []})])
    store.flush()
    import_reference(store, POOL)
    n = reference.pools()[POOL]
    assert len(melting_points(store)) == 1  # the lab's own only
    assert len(melting_points(store, source="reference")) == n
    assert len(melting_points(store, source="all")) == n + 1


# -- shakelab reference


def test_cli_lists_the_pools_and_a_pools_runs(capsys):
    from server.cli import main

    assert main(["reference", "list"]) == 0
    out = capsys.readouterr().out
    for name, n in reference.pools().items():
        assert re.search(rf"^\| {name} \| {n} \|", out, re.M), name
    assert main(["reference", "list", "--runs", POOL]) == 0
    rows = [x for x in capsys.readouterr().out.splitlines() if re.match(r"\| \d+ \|", x)]
    assert len(rows) == reference.pools()[POOL]


def test_cli_names_the_pools_for_an_unknown_one(capsys):
    from server.cli import main

    assert main(["reference", "fit", "no-such-pool"]) == 2
    assert f"no pool 'no-such-pool'; the pools are {', '.join(reference.pools())}" in capsys.readouterr().err
    assert main(["reference", "fit", POOL, "--bootstrap", "-1"]) == 2
    assert "allowed 0 to 10000" in capsys.readouterr().err


def test_cli_fit_prints_the_pools_fit_row(capsys):
    from server.cli import main

    assert main(["reference", "fit", POOL, "--bootstrap", "0"]) == 0
    out = capsys.readouterr().out
    assert reference.fit_row(POOL, reference.load(POOL), n_bootstrap=0) in out.splitlines()


def test_cli_report_writes_the_pools_report(tmp_path, capsys):
    from server.cli import main

    out = tmp_path / "reports" / f"{POOL}.md"
    assert main(["reference", "report", POOL, "--bootstrap", "0", "--out", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == reference.report(POOL, n_bootstrap=0)


def test_cli_report_links_its_figure_relative_to_the_report(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    from server.cli import main

    out, fig = tmp_path / "r" / "pool.md", tmp_path / "figs" / "pool.png"
    args = ["reference", "report", POOL, "--bootstrap", "0", "--out", str(out), "--figure", str(fig)]
    assert main(args) == 0
    (link,) = re.findall(r"!\[[^]]*\]\(([^)]+)\)", out.read_text(encoding="utf-8"))
    assert (out.parent / link).resolve() == fig.resolve() and fig.stat().st_size > 10_000


def test_cli_import_into_the_configured_store_is_idempotent(tmp_path, monkeypatch, capsys):
    from server.cli import main

    monkeypatch.setenv("SHAKELAB_DATA_DIR", str(tmp_path))
    monkeypatch.delenv("SHAKELAB_DATABASE_URL", raising=False)
    n = reference.pools()[POOL]
    assert main(["reference", "import", "--pool", POOL]) == 0
    assert f"{n} runs imported, 0 already in the store" in capsys.readouterr().out
    assert main(["reference", "import", "--pool", POOL]) == 0
    assert f"0 runs imported, {n} already in the store" in capsys.readouterr().out
    with sqlite3.connect(tmp_path / "shakelab.db") as db:
        assert db.execute("select count(*) from runs").fetchone()[0] == n


# -- REST


@pytest.fixture
def client(tmp_path):
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings

    with TestClient(create_app(Settings(data_dir=tmp_path, token="t", flush_interval_s=0.05))) as c:
        yield c


def test_rest_lists_the_pools_and_gives_a_pools_points_and_fit(client):
    listed = client.get("/api/reference").json()
    assert {p["name"]: p["runs"] for p in listed["pools"]} == reference.pools()
    assert listed["runs"] == len(reference.load())
    reply = client.get("/api/reference/points", params={"pool": POOL})
    assert reply.status_code == 200, reply.text
    body = reply.json()
    runs = reference.load(POOL)
    assert sorted(p["reference_id"] for p in body["points"]) == sorted(r.id for r in runs)
    assert not any(p["censored"] for p in body["points"])
    g = np.array([p["gamma_f"] for p in body["points"]])
    tau = np.array([p["tau_s"] for p in body["points"]])
    gamma_c, nu, a = _independent_fit(g, tau)
    assert body["fit"]["gamma_c"] == pytest.approx(gamma_c, abs=2e-3)
    assert body["fit"]["nu"] == pytest.approx(nu, rel=5e-3)
    assert body["fit"]["A"] == pytest.approx(a, rel=1e-2)
    k6 = client.get("/api/reference/points", params={"pool": POOL, "n_c": 6}).json()
    assert all(p["tau_s"] > 0 for p in k6["points"]) and k6["n_c"] == 6


def test_rest_names_the_pools_for_an_unknown_one(client):
    reply = client.get("/api/reference/points", params={"pool": "no-such-pool"})
    assert reply.status_code == 404
    assert f"the pools are {', '.join(reference.pools())}" in reply.json()["detail"]
    assert client.get("/api/reference/points").status_code == 422  # pool is required


def test_rest_fits_choose_the_lab_the_reference_runs_or_both(client):
    from server.reference_import import import_reference

    store = client.app.state.store
    assert client.get("/api/fits/melting-time").status_code == 422  # a fresh store: no runs of its own
    import_reference(store, POOL)
    n = reference.pools()[POOL]
    lab = client.get("/api/fits/melting-time")
    assert lab.status_code == 422 and "no finished runs" in lab.json()["detail"], lab.text
    ref = client.get("/api/fits/melting-time", params={"source": "reference"})
    assert ref.status_code == 200, ref.text
    assert len(ref.json()["points"]) == n
    both = client.get("/api/fits/melting-time", params={"source": "all"}).json()
    assert len(both["points"]) == n
    bad = client.get("/api/fits/melting-time", params={"source": "bench"})
    assert bad.status_code == 422 and "reference" in bad.text


# -- the melting-time page


PAGE_TIMEOUT_MS = 60_000  # the page fixture's wait: the first render of the fits on a busy machine


@pytest.mark.browser
def test_the_melting_page_of_a_fresh_service_shows_the_reference_runs_apart_from_the_labs(tmp_path, page):
    web = pytest.importorskip("test_web_dashboards")
    pools = reference.pools()
    first, other = list(pools)[0], POOL
    pg = page
    with web._running_service(tmp_path) as base:
        pg.goto(f"{base}/web/melting.html")
        # no runs of its own: the page opens on the first pool of reference twin runs
        pg.wait_for_function(f"document.body.dataset.referencePoints === '{pools[first]}'")
        assert pg.locator('select[name="reference"]').input_value() == first
        assert pg.locator('select[name="reference"] option').count() == len(pools) + 1
        assert document_points(pg) == "0", "the lab's own set holds no run"
        summary = pg.locator("#fit-summary")
        assert summary.locator(f'[data-set="reference twin runs ({first})"]').count() == 1
        assert "no finished runs" in summary.inner_text()
        legend = pg.locator("#plot-linear .legend").text_content()
        assert f"reference twin runs ({first})" in legend
        pg.select_option('select[name="reference"]', other)
        pg.wait_for_function(f"document.body.dataset.referencePoints === '{pools[other]}'")
        assert f"reference={other}" in pg.url
        shown = summary.locator(f'[data-set="reference twin runs ({other})"] [data-role="gamma-c"]')
        gamma_c = float(shown.inner_text())
        assert gamma_c == pytest.approx(_independent_fit(*_pool_rows(other))[0], abs=6e-3)
        web._shot(pg, "melting-reference")
        pg.select_option('select[name="reference"]', "")
        pg.wait_for_function("document.body.dataset.referencePoints === ''")


def document_points(pg) -> str:
    return pg.evaluate("document.body.dataset.points")


def _pool_rows(pool):
    rows = _rows("select r.gamma_f, r.tau_m_s from runs r join pool_runs p on p.run_id = r.id "
                 "where p.pool = ?", pool)
    return np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
