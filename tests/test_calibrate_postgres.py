"""A calibration study on PostgreSQL: Optuna's tables and its own schema revision beside the store's in
one database (the store's revision in shakelab_schema_version), trials that resume from a second
connection, and a material set. Skipped without PostgreSQL's server binaries or psycopg (see
tests/test_server_postgres.py, whose throw-away server this uses)."""

from sqlalchemy import text
from test_server_postgres import pg_url  # noqa: F401

from server.calibrate import (
    CalibrationConfig,
    StageResult,
    bench_target,
    material_set,
    open_study,
    run_study,
    save_best,
    trials_done,
)
from server.database import make_engine, migrate

SPACE = {"parameters": {"k_n": {"low": 1.2e4, "high": 9.6e4, "scale": "log"}}, "fixed": {"kt_over_kn": 0.004}}


def test_a_study_in_the_stores_postgresql_database(pg_url):  # noqa: F811
    engine = make_engine(pg_url)
    migrate(engine)
    config = CalibrationConfig(space=SPACE, stages=2, lattice=6, realizations=1, sampler_seed=0, prep_s=0.05)
    study = open_study(pg_url, "pg", config, bench_target())
    run_study(study, lambda ctx, stage: StageResult(ctx.materials["k_n"] / 1e4), budget=3, progress=False)
    migrate(engine)  # the store's next start leaves Optuna's revision alone
    with engine.connect() as conn:
        assert conn.execute(text("SELECT version_num FROM shakelab_schema_version")).scalar()
        assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar().startswith("v")
        assert conn.execute(text("SELECT count(*) FROM trials")).scalar() == 3
    resumed = open_study(pg_url, "pg")
    run_study(resumed, lambda ctx, stage: StageResult(1.0), budget=4, progress=False)
    assert trials_done(resumed) == 4
    save_best(resumed, engine, "pg-best")
    assert material_set(engine, "pg-best")["kt_over_kn"] == 0.004
