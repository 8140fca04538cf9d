"""The run store on a real SQLite file: schema by Alembic, WAL and foreign keys, the batched writer,
series cursors, and runs a crash left active marked interrupted at the next start."""

import sqlite3
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text
from sqlalchemy.exc import IntegrityError

from server.app import create_app
from server.database import make_engine, migrate
from server.settings import Settings
from server.store import Store


def _run_row(**over):
    row = dict(kind="twin", role="twin", status="running", gamma0=1.68, gamma_f=3.5, f0_hz=125.0,
               f_hz=60.0, prep_s=0.0, duration=5.0, lattice=4, model="spherocube", preset="standard",
               seed=0, protocol={"segments": []})
    row.update(over)
    return row


@pytest.fixture
def store(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'runs.db'}")
    migrate(engine)
    s = Store(engine, flush_interval_s=0.2)
    s.start()
    yield s
    s.close()


def test_schema_is_migrated_with_wal_and_foreign_keys(tmp_path, store):
    db = sqlite3.connect(tmp_path / "runs.db")
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("SELECT version_num FROM shakelab_schema_version").fetchone()[0] == "0004"
    tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"runs", "series_chunks", "events", "rdf_snapshots", "frames", "fits"} <= tables
    with store.engine.begin() as conn:
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
    with pytest.raises(IntegrityError), store.engine.begin() as conn:
        conn.execute(text("INSERT INTO events (run_id, kind, source, created_at) "
                          "VALUES (999, 'note', 'test', '2026-01-01')"))
    # a second migration of an up-to-date database changes nothing
    migrate(store.engine)
    assert db.execute("SELECT count(*) FROM shakelab_schema_version").fetchone()[0] == 1


def test_a_store_with_its_revision_in_alembic_version_gets_it_moved(tmp_path):
    """A store created when its revision lived in Alembic's default table: migrate moves it to the
    store's own table (Optuna's study keeps its revision in ``alembic_version``) and upgrades it."""
    engine = make_engine(f"sqlite:///{tmp_path / 'old.db'}")
    migrate(engine)
    with engine.begin() as conn:  # the layout of a store of revision 0001 before the move
        conn.execute(text("DROP TABLE shakelab_schema_version"))
        conn.execute(text("DROP TABLE material_sets"))
        conn.execute(text("ALTER TABLE runs DROP COLUMN last_data_at"))
        conn.execute(text("ALTER TABLE runs DROP COLUMN materials"))
        conn.execute(text("CREATE TABLE alembic_version (version_num VARCHAR(32) NOT NULL PRIMARY KEY)"))
        conn.execute(text("INSERT INTO alembic_version VALUES ('0001')"))
    migrate(engine)
    db = sqlite3.connect(tmp_path / "old.db")
    tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert "alembic_version" not in tables and "material_sets" in tables
    assert db.execute("SELECT version_num FROM shakelab_schema_version").fetchall() == [("0004",)]


def test_a_store_of_revision_0003_gets_the_runs_materials_column(tmp_path):
    """Revision 0004 adds ``runs.materials`` to an existing store; its runs read as the defaults, {}."""
    from alembic import command

    from server.database import alembic_config
    from server.schemas import run_out

    url = f"sqlite:///{tmp_path / 'old.db'}"
    engine = make_engine(url)
    cfg = alembic_config(url)
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0003")
    db = sqlite3.connect(tmp_path / "old.db")
    assert "materials" not in {r[1] for r in db.execute("PRAGMA table_info(runs)")}
    db.execute("INSERT INTO runs (kind, role, status, gamma0, gamma_f, f0_hz, f_hz, prep_s, duration, "
               "lattice, model, preset, seed, protocol, created_at, tau_m_censored, n_escaped) VALUES "
               "('twin', 'twin', 'completed', 1.68, 3.5, 125, 60, 0, 5, 4, 'spherocube', 'standard', 0, "
               "'{}', '2026-01-01 00:00:00', 0, 0)")
    db.commit()
    migrate(engine)
    assert db.execute("SELECT version_num FROM shakelab_schema_version").fetchall() == [("0004",)]
    assert "materials" in {r[1] for r in db.execute("PRAGMA table_info(runs)")}
    s = Store(engine)
    (old,), _ = s.list_runs()
    assert old.materials is None and run_out(old)["materials"] == {}
    (new,) = s.create_runs([_run_row(materials={"shared_contacts": True, "friction_wall": 0.3})])
    assert run_out(s.get_run(new.id))["materials"] == {"shared_contacts": True, "friction_wall": 0.3}


def test_writer_batches_samples_into_few_commits(tmp_path, store):
    (run,) = store.create_runs([_run_row()])
    n_calls = 200
    for i in range(n_calls):
        store.append_samples(run.id, "gamma", [i * 1e-3], [float(i)])
    deadline = time.monotonic() + 2.0
    db = sqlite3.connect(tmp_path / "runs.db")
    while time.monotonic() < deadline:
        total = db.execute("SELECT coalesce(sum(n), 0) FROM series_chunks").fetchone()[0]
        if total == n_calls:
            break
        time.sleep(0.02)
    assert total == n_calls, "the writer did not commit within its interval"
    chunks = db.execute("SELECT count(*) FROM series_chunks").fetchone()[0]
    assert chunks <= 3, f"{n_calls} appends became {chunks} chunks: the writer is not batching"


def test_series_read_back_exactly_with_cursor(store):
    (run,) = store.create_runs([_run_row()])
    rng = np.random.default_rng(1)
    parts = [(np.sort(rng.normal(size=50)) + k, rng.normal(size=50), rng.random(50)) for k in range(3)]
    cursors = []
    for t, v, s in parts:
        store.append_samples(run.id, "gamma", t, v, s)
        store.flush()
        cursors.append(store.read_series(run.id, "gamma").cursor)
    whole = store.read_series(run.id, "gamma")
    np.testing.assert_array_equal(whole.t, np.concatenate([p[0] for p in parts]))
    np.testing.assert_array_equal(whole.v, np.concatenate([p[1] for p in parts]))
    np.testing.assert_array_equal(whole.sigma, np.concatenate([p[2] for p in parts]))
    rest = store.read_series(run.id, "gamma", since=cursors[0])
    np.testing.assert_array_equal(rest.v, np.concatenate([parts[1][1], parts[2][1]]))
    assert store.read_series(run.id, "gamma", since=cursors[-1]).t.size == 0
    assert store.read_series(run.id, "gamma", since=cursors[-1]).cursor == cursors[-1]
    assert store.count_samples(run.id, "gamma") == 150


def test_mismatched_sample_arrays_are_refused(store):
    (run,) = store.create_runs([_run_row()])
    with pytest.raises(ValueError, match="3 times but 2 values"):
        store.append_samples(run.id, "gamma", [0, 1, 2], [0, 1])


def test_restart_marks_active_runs_interrupted_and_keeps_their_data(tmp_path):
    settings = Settings(data_dir=tmp_path, token="t0ken")
    app = create_app(settings)
    store = app.state.store
    running, queued, done = store.create_runs([_run_row(), _run_row(status="queued"),
                                               _run_row(status="completed")])
    store.append_samples(running.id, "phi_s", [0.0, 0.1], [1.0, 0.9])
    store.close()  # the process "dies" here: nothing marks the runs over

    with TestClient(create_app(settings)) as client:
        by_id = {r["id"]: r for r in client.get("/api/runs").json()["items"]}
        assert by_id[running.id]["status"] == "interrupted"
        assert by_id[queued.id]["status"] == "interrupted"
        assert by_id[done.id]["status"] == "completed"
        assert "stopped" in by_id[running.id]["error"]
        assert client.get(f"/api/runs/{running.id}/series/phi_s").json()["v"] == [1.0, 0.9]


def test_tables_and_first_migration_describe_the_same_schema(store):
    """The ORM tables and the Alembic revisions must not drift apart: autogenerate finds nothing."""
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from server.tables import Base

    with store.engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"version_table": "shakelab_schema_version"})
        diff = compare_metadata(ctx, Base.metadata)
    assert diff == []
