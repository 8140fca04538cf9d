"""The database behind the run store: engine (SQLite in WAL mode with foreign keys on), Alembic
migrations at start-up, and the recovery of runs a crash left active.

The store's schema revision is kept in its own table, ``shakelab_schema_version``, not in Alembic's
default ``alembic_version``: the calibration's Optuna study (server/calibrate.py) lives in the same
database with its own tables, and Optuna keeps its own schema revision in ``alembic_version``. A store
created before keeps its revision there; :func:`migrate` moves it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from datetime import UTC, datetime
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, create_engine, event, func, inspect, select, text, update

from server.tables import ACTIVE_STATUSES, Event, Run, SeriesChunk

MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"

VERSION_TABLE = "shakelab_schema_version"
"""Alembic's version table of the run store (``alembic_version`` is Optuna's, see the module docstring)."""

INTERRUPTED_ERROR = "the service stopped while this run was active; the data recorded until then is kept"


def utcnow() -> datetime:
    return datetime.now(UTC)


def make_engine(url: str) -> Engine:
    """An engine for ``url``; on SQLite every connection gets WAL, foreign keys and a busy timeout.

    WAL lets the stream readers read while the batched writer writes; the busy timeout (10 s) makes a
    second writer (a request marking an event) wait for the batch instead of failing.
    """
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"timeout": 10.0, "check_same_thread": False})

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn, _record) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA foreign_keys=ON")
            # NORMAL in WAL mode: a commit survives a crash of the process (kill -9); only an OS crash
            # or power cut can lose the last transactions, never corrupt the file.
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        return engine
    return create_engine(url, pool_pre_ping=True)


def alembic_config(url: str) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def migrate(engine: Engine) -> None:
    """Bring the schema to the newest revision (creates it on an empty database)."""
    cfg = alembic_config(engine.url.render_as_string(hide_password=False))
    with engine.begin() as conn:
        _move_version_table(conn, cfg)
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "head")


def _move_version_table(conn, cfg: Config) -> None:
    """A store whose revision is in ``alembic_version`` (before it had its own table) gets it moved to
    ``VERSION_TABLE``; revisions there that are not the store's (Optuna's) stay."""
    names = set(inspect(conn).get_table_names())
    if "alembic_version" not in names or VERSION_TABLE in names:
        return
    ours = {rev.revision for rev in ScriptDirectory.from_config(cfg).walk_revisions()}
    rows = [r[0] for r in conn.execute(text("SELECT version_num FROM alembic_version"))]
    mine = [r for r in rows if r in ours]
    if not mine:
        return
    conn.execute(text(f"CREATE TABLE {VERSION_TABLE} (version_num VARCHAR(32) NOT NULL, "
                      f"CONSTRAINT {VERSION_TABLE}_pkc PRIMARY KEY (version_num))"))
    for rev in mine:
        conn.execute(text(f"INSERT INTO {VERSION_TABLE} (version_num) VALUES (:v)"), {"v": rev})
        conn.execute(text("DELETE FROM alembic_version WHERE version_num = :v"), {"v": rev})
    if len(mine) == len(rows):
        conn.execute(text("DROP TABLE alembic_version"))


def read_only_copy(database: Path, to: Path) -> Engine:
    """An engine on a consistent copy (SQLite's backup) at ``to`` of the SQLite file ``database``,
    upgraded to this schema there, for reading another store without writing it: one in use has its
    write-ahead log beside it, which the reader must see (and then leaves its shared-memory file there);
    one without — carried, committed — is read as immutable, so nothing is added to its folder."""
    import sqlite3

    how = "mode=ro" if database.with_name(database.name + "-wal").exists() else "immutable=1"
    src, dst = sqlite3.connect(f"file:{database}?{how}", uri=True), sqlite3.connect(to)
    try:
        src.backup(dst)
    finally:
        src.close()
        dst.close()
    engine = make_engine(f"sqlite:///{to}")
    migrate(engine)  # a store from an older version of shakelab reads as this schema
    return engine


def mark_interrupted(engine: Engine, running_elsewhere: Callable[[list[int]], Collection[int]] | None = None
                     ) -> list[int]:
    """Runs left queued or running by a previous process become ``interrupted``; returns their ids.

    Each ends when its data last reached the store (``ended_at``: the run's ``last_data_at``, else its
    newest event's time, else now), and one not melted is censored at the time it covered after its
    quench (its progress or newest sample; none if it never got past the quench).

    ``running_elsewhere(active ids)`` names the active runs another live process is running now (a sweep
    started from the command line); those are left as they are."""
    now = utcnow()
    with engine.begin() as conn:
        rows = conn.execute(select(Run.id, Run.progress, Run.tau_m_s, Run.last_data_at)
                            .where(Run.status.in_(ACTIVE_STATUSES))).all()
        if rows and running_elsewhere is not None:
            alive = set(running_elsewhere([r.id for r in rows]))
            rows = [r for r in rows if r.id not in alive]
        for row in rows:
            last_event = conn.scalar(select(func.max(Event.created_at)).where(Event.run_id == row.id))
            last_sample = conn.scalar(select(func.max(SeriesChunk.t_last))
                                      .where(SeriesChunk.run_id == row.id))
            ended = row.last_data_at or last_event or now
            values = {"status": "interrupted", "ended_at": ended, "error": INTERRUPTED_ERROR}
            if row.tau_m_s is None:
                reached = [x for x in ((row.progress or {}).get("t_s"), last_sample)
                           if x is not None and math.isfinite(x)]
                covered = max(reached) if reached else None
                bounded = covered is not None and covered > 0
                values.update(tau_m_censored=bounded, tau_m_lower_s=float(covered) if bounded else None)
            conn.execute(update(Run).where(Run.id == row.id).values(**values))
    return [r.id for r in rows]
