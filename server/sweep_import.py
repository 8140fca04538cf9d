"""Gathering one sweep's runs from another data folder into this store: the way back from
:func:`server.sweep.carry_sweep`.

A long sweep goes on in several data folders — one run each, side by side, or carried from session to
session — so its finished runs end up in several stores. :func:`import_sweep` copies the runs of sweep
``name`` that another folder's store holds into this one (``shakelab sweep --import NAME --from DIR``):
their columns (status, τ_m, escapes, progress, wall times), series, events and g(r) snapshots, and the
checkpoint of a run not done, so that ``--resume NAME`` continues it here. The service's dashboards, the
melting-time fit by sweep and ``tools/melting_report.py`` then see every run of the sweep in one place.

Which copy of a run wins: runs are matched by their point (Γ_f, realization); the same sweep name with
the same parameters has the same seeds everywhere (``SweepSpec.run_seed``). A run is copied when this
store lacks its point, or holds it less far along (not started, or stopped earlier) and no process runs
it here; a run done here (completed or failed) is never replaced. A run still running there is left,
unless no process holds it there any more (its process died): it comes as ``interrupted``. Frame files
do not travel (a carried store has none), so an imported run has no frame references: its layer view
is not available here.

The source database is read from a consistent copy (SQLite's backup), upgraded to this schema there,
never written; a source folder without a write-ahead log (carried, committed) gets no files added.
Units: SI; times in s from the quench.
"""

from __future__ import annotations

import math
import os
import shutil
import sqlite3
import tempfile
from dataclasses import dataclass
from pathlib import Path

from alembic.util import CommandError
from sqlalchemy import insert, select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from server.database import read_only_copy, utcnow
from server.store import Store
from server.sweep import (
    SKIPPED_STATUSES,
    SweepError,
    _claim,
    _diff,
    clear_run_data,
    run_files,
    run_holders,
    sweep_names,
    sweep_runs,
)
from server.tables import Event, RdfSnapshot, Run, SeriesChunk

RUN_COLUMNS = ("status", "started_at", "ended_at", "error", "progress", "tau_m_s", "tau_m_censored",
               "tau_m_lower_s", "n_escaped")
"""What a run's row says about how it went; the rest (Γ_f, seed, lattice, protocol …) the sweep fixes."""

DIED_THERE = ("found running where no process held it (its process ended without stopping it); start "
              "the sweep again to resume it from its checkpoint")

IMPORTED_NOTE = "imported from "  # an imported run's note; then the source folder and its run id there


@dataclass
class ImportedRun:
    """What happened to one run of the source's sweep: ``imported`` as ``run_id`` here, or skipped
    with ``why``."""

    source_id: int
    gamma_f: float
    realization: int
    status: str  # the source run's status
    run_id: int | None
    imported: bool
    why: str = ""


def import_sweep(store: Store, data_dir, source, name: str) -> list[ImportedRun]:
    """Copy the runs of sweep ``name`` from the data folder ``source`` (its ``shakelab.db`` and
    ``sweeps/<name>/*.checkpoint``) into ``store`` (whose data folder is ``data_dir``); returns one
    :class:`ImportedRun` per run of the sweep there, in Γ_f and realization order.

    Raises SweepError when the source has no such store or sweep, is this store, or holds the sweep
    with other parameters than this store's sweep of that name."""
    source = Path(source)
    database = source / "shakelab.db"
    try:
        found = database.is_file()
    except OSError as exc:  # a name too long, a folder not readable: nothing to import either way
        raise SweepError(f"{source}: cannot be read ({exc.strerror}); give a data folder") from None
    if not found:
        raise SweepError(f"{source}: no shakelab.db there; give a data folder (a carried one, or another "
                         "session's SHAKELAB_DATA_DIR)")
    url = store.engine.url
    own = url.database if url.get_backend_name() == "sqlite" else None
    if own and Path(own).resolve() == database.resolve():
        raise SweepError(f"{source} is this store's own data folder; give another one")
    with tempfile.TemporaryDirectory(prefix="shakelab-import-") as tmp:
        try:
            engine = read_only_copy(database, Path(tmp) / "source.db")
        except (sqlite3.DatabaseError, SQLAlchemyError, CommandError) as exc:
            raise SweepError(f"{database} is not a shakelab store this version can read ({exc})") from None
        try:
            theirs = Store(engine)
            try:
                return _import(store, data_dir, theirs, source, name)
            finally:
                theirs.close()
        finally:
            engine.dispose()


def _import(store: Store, data_dir, theirs: Store, source: Path, name: str) -> list[ImportedRun]:
    there = sweep_runs(theirs, name)
    if not there:
        known = sweep_names(theirs)
        raise SweepError(f"{source} holds no sweep named {name!r}; it holds: "
                         f"{', '.join(known) if known else 'none'}")
    ident = there[0][1]["spec"]
    stored = sweep_runs(store, name)
    here = {(round(r.gamma_f, 9), d["realization"]): r for r, d in stored}
    for _, detail in stored[:1]:
        if detail.get("spec") != ident:
            raise SweepError(f"sweep {name!r} exists here with other parameters than in {source} "
                             f"({_diff(detail.get('spec'), ident, 'there')}); only the same sweep can be "
                             "gathered")
    out = []
    for run, detail in sorted(there, key=lambda rd: (rd[0].gamma_f, rd[1]["realization"])):
        point = (round(run.gamma_f, 9), detail["realization"])
        mine = here.get(point)
        if run.status == "running" and not run_holders(source, name, [run.id]):
            # no process holds it there: the one that ran it died (a session cut short, kill -9) and
            # left it as it was at its last store, resumable from its checkpoint like a stopped run
            run.status, run.error = "interrupted", DIED_THERE
        item = ImportedRun(run.id, point[0], point[1], run.status, mine.id if mine else None, False)
        out.append(item)
        if run.status in ("queued", "running"):
            item.why = (f"{run.status} there: not started" if run.status == "queued" else
                        "running there: stop that sweep (SIGTERM) and import again")
            continue
        if mine is not None:
            if mine.seed != run.seed:
                item.why = f"seed {run.seed} there, {mine.seed} here: not the same run"
                continue
            if mine.status in SKIPPED_STATUSES:
                item.why = f"{mine.status} here"
                continue
            reached_there, reached_here = _reached(theirs, run), _reached(store, mine)
            if reached_there <= reached_here:
                item.why = f"here it reached {reached_here[1]:.2f} s, there {reached_there[1]:.2f} s"
                continue
        lock = _claim(data_dir, name, mine.id) if mine is not None else None
        if mine is not None and lock is None:
            item.why = "a sweep process runs it here"
            continue
        try:
            item.run_id = _copy_run(store, theirs, run, detail, mine, source)
            _place_checkpoint(data_dir, source, name, run, item.run_id)
            item.imported = True
        finally:
            if lock is not None:
                os.close(lock)
    return out


def _reached(store: Store, run: Run) -> tuple[int, float]:
    """How far a run got: (1 when completed, else 0; simulated time reached, s)."""
    t = (run.progress or {}).get("t_s")
    if t is None:
        last = store.last_sample(run.id, "phi_s")
        t = last[0] if last is not None else -math.inf
    return int(run.status == "completed"), float(t)


def _copy_run(store: Store, theirs: Store, run: Run, detail: dict, mine: Run | None, source: Path) -> int:
    """Write ``run`` (with its data) from ``theirs`` into ``store`` as ``mine`` (replacing what that
    holds) or as a new run of the sweep; returns its id here."""
    columns = {c: getattr(run, c) for c in RUN_COLUMNS} | {"frames_path": None}
    if mine is not None:
        clear_run_data(store, mine.id)
    store.flush()
    with Session(theirs.engine) as s:
        chunks = [dict(name=c.name, n=c.n, t_first=c.t_first, t_last=c.t_last, t=c.t, v=c.v, sigma=c.sigma)
                  for c in s.scalars(select(SeriesChunk).where(SeriesChunk.run_id == run.id)
                                     .order_by(SeriesChunk.id))]
        events = [dict(t_s=e.t_s, kind=e.kind, detail=e.detail, source=e.source, created_at=e.created_at)
                  for e in s.scalars(select(Event).where(Event.run_id == run.id, Event.kind != "sweep")
                                     .order_by(Event.id))]
        rdf = [dict(t_s=g.t_s, r=g.r, g=g.g)
               for g in s.scalars(select(RdfSnapshot).where(RdfSnapshot.run_id == run.id)
                                  .order_by(RdfSnapshot.id))]
    # the run, its membership and its data in one transaction: a failed import leaves no half run
    with Session(store.engine, expire_on_commit=False) as s, s.begin():
        if mine is None:
            row = {c.name: getattr(run, c.name) for c in Run.__table__.columns
                   if c.name not in ("id", "linked_run_id")}
            target = Run(**(row | columns))
            s.add(target)
            s.flush()
            s.add(Event(run_id=target.id, t_s=None, kind="sweep", source="sweep", created_at=utcnow(),
                        detail=dict(detail)))
        else:
            target = s.get(Run, mine.id)
            for key, value in columns.items():
                setattr(target, key, value)
        run_id = target.id
        for rows, table in ((chunks, SeriesChunk), (events, Event), (rdf, RdfSnapshot)):
            if rows:
                s.execute(insert(table), [r | {"run_id": run_id} for r in rows])
        s.add(Event(run_id=run_id, t_s=None, kind="note", source="sweep", created_at=utcnow(),
                    detail={"text": f"{IMPORTED_NOTE}{source} (run {run.id} there)"}))
    return run_id


def _place_checkpoint(data_dir, source: Path, name: str, run: Run, run_id: int) -> None:
    """Give the imported run its source checkpoint (a run not done resumes from it here), and drop the
    frame file and checkpoint of the copy it replaced, which belong to the data that went."""
    frames, checkpoint = run_files(data_dir, name, run_id)
    frames.unlink(missing_ok=True)
    checkpoint.unlink(missing_ok=True)
    theirs = run_files(source, name, run.id)[1]
    if run.status not in SKIPPED_STATUSES and theirs.exists():
        checkpoint.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(theirs, checkpoint)


__all__ = ["IMPORTED_NOTE", "ImportedRun", "import_sweep"]
