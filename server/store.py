"""The run store: a batched writer for what runs produce, and the reads the API and the stream serve.

What a run produces at a high rate (samples, events, g(r) snapshots, frame references, progress) is
buffered in memory and committed by one writer thread every ``flush_interval_s`` (0.5 s by default) in
one transaction, so a ``kill -9`` of the service loses at most the batch being collected. Control-plane
writes (creating a run, changing its status, an operator's mark) are committed at once.

Every commit increases :attr:`Store.generation`; the live streams wait for it to change instead of
polling the database.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sqlalchemy import Engine, func, select, update
from sqlalchemy.orm import Session

from server.database import utcnow
from server.tables import Event, FrameRef, RdfSnapshot, Run, SeriesChunk

log = logging.getLogger("shakelab.store")

_F8 = np.dtype("<f8")


def pack(values) -> bytes:
    return np.ascontiguousarray(values, dtype=_F8).tobytes()


def unpack(blob: bytes | None) -> np.ndarray | None:
    return None if blob is None else np.frombuffer(blob, dtype=_F8)


@dataclass
class SeriesSlice:
    """Samples of one series newer than a cursor; ``cursor`` is what the next read passes as ``since``."""

    name: str
    t: np.ndarray
    v: np.ndarray
    sigma: np.ndarray | None
    cursor: int


@dataclass
class _Batch:
    samples: dict = field(default_factory=lambda: defaultdict(lambda: ([], [], [])))
    events: list = field(default_factory=list)
    rdf: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    run_updates: dict = field(default_factory=lambda: defaultdict(dict))

    def empty(self) -> bool:
        return not (self.samples or self.events or self.rdf or self.frames or self.run_updates)


class Store:
    """Reads and writes of runs and their data over one SQLAlchemy engine."""

    def __init__(self, engine: Engine, flush_interval_s: float = 0.5, sample_trace: Path | None = None):
        self.engine = engine
        self.flush_interval_s = flush_interval_s
        self.generation = 0
        self.last_write_error: str | None = None
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._batch = _Batch()
        self._submitted = 0  # submissions accepted so far
        self._committed = 0  # submissions committed (or dropped after an error) so far
        self._wake = threading.Event()
        self._stop = False
        self._thread: threading.Thread | None = None
        self._trace_fd = None
        self._trace_counts: dict = defaultdict(int)
        if sample_trace is not None:
            self._trace_fd = os.open(sample_trace, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    # -- the writer ---------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._writer, name="shakelab-store-writer", daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Commit what is pending and stop the writer."""
        if self._thread is not None:
            self.flush()
            self._stop = True
            self._wake.set()
            self._thread.join(timeout=10)
            self._thread = None
        if self._trace_fd is not None:
            os.close(self._trace_fd)
            self._trace_fd = None

    def _writer(self) -> None:
        while not self._stop:
            self._wake.wait(self.flush_interval_s)
            self._wake.clear()
            self._commit_pending()

    def _trace(self, what: str) -> None:
        # os.write, not a buffered file: the line is the kernel's once written, a kill -9 cannot lose it
        os.write(self._trace_fd, f"{time.time():.6f} {what}\n".encode())

    def _commit_pending(self) -> None:
        with self._lock:
            batch, self._batch = self._batch, _Batch()
            upto = self._submitted
            if self._trace_fd is not None and batch.samples:
                for run_id, name in batch.samples:
                    self._trace(f"swap {run_id} {name} {self._trace_counts[(run_id, name)]}")
        if not batch.empty():
            try:
                self._write(batch)
                if self._trace_fd is not None and batch.samples:
                    self._trace("commit")
            except Exception as exc:  # noqa: BLE001 - a bad batch must not stop the writer
                self.last_write_error = f"{type(exc).__name__}: {exc}"
                log.exception("store: a batch could not be written and was dropped")
        with self._cond:
            self._committed = upto
            self.generation += 1
            self._cond.notify_all()

    def _write(self, batch: _Batch) -> None:
        with Session(self.engine) as s, s.begin():
            for (run_id, name), (ts, vs, sigmas) in batch.samples.items():
                t = np.concatenate(ts)
                v = np.concatenate(vs)
                sig = None
                if all(x is not None for x in sigmas):
                    sig = pack(np.concatenate(sigmas))
                elif any(x is not None for x in sigmas):
                    sig = pack(np.concatenate([np.full(len(tt), np.nan) if x is None else x
                                               for tt, x in zip(ts, sigmas, strict=True)]))
                s.add(SeriesChunk(run_id=run_id, name=name, n=len(t), t_first=float(t[0]),
                                  t_last=float(t[-1]), t=pack(t), v=pack(v), sigma=sig))
            for run_id, t_s, kind, detail, source in batch.events:
                s.add(Event(run_id=run_id, t_s=t_s, kind=kind, detail=detail, source=source,
                            created_at=utcnow()))
            for run_id, t_s, r, g in batch.rdf:
                s.add(RdfSnapshot(run_id=run_id, t_s=t_s, r=pack(r), g=pack(g)))
            for run_id, k, t_s, path in batch.frames:
                s.add(FrameRef(run_id=run_id, k=k, t_s=t_s, path=path))
            for run_id, values in batch.run_updates.items():
                s.execute(update(Run).where(Run.id == run_id).values(**values))
            with_data = ({run_id for run_id, _ in batch.samples} | {e[0] for e in batch.events}
                         | {r[0] for r in batch.rdf} | {f[0] for f in batch.frames})
            if with_data:
                s.execute(update(Run).where(Run.id.in_(with_data)).values(last_data_at=utcnow()))

    def _submit(self, fill) -> None:
        with self._lock:
            fill(self._batch)
            self._submitted += 1

    def flush(self, timeout: float = 30.0) -> None:
        """Block until everything submitted before this call is committed."""
        with self._cond:
            target = self._submitted
            if self._committed >= target:
                return
        if self._thread is None:
            self._commit_pending()
            return
        self._wake.set()
        with self._cond:
            self._cond.wait_for(lambda: self._committed >= target, timeout=timeout)

    # -- batched writes -----------------------------------------------------------------------------

    def append_samples(self, run_id: int, name: str, t, v, sigma=None) -> None:
        """Queue samples of series ``name``: times ``t`` (s from the quench), values ``v``, optional
        uncertainties ``sigma`` (same unit as ``v``)."""
        t = np.asarray(t, dtype=_F8).ravel()
        v = np.asarray(v, dtype=_F8).ravel()
        if t.shape != v.shape:
            raise ValueError(f"series {name}: {t.size} times but {v.size} values")
        if t.size == 0:
            return
        sig = None if sigma is None else np.asarray(sigma, dtype=_F8).ravel()
        if sig is not None and sig.shape != t.shape:
            raise ValueError(f"series {name}: {t.size} times but {sig.size} uncertainties")

        def fill(b: _Batch) -> None:
            ts, vs, sigmas = b.samples[(run_id, name)]
            ts.append(t)
            vs.append(v)
            sigmas.append(sig)
            if self._trace_fd is not None:
                self._trace_counts[(run_id, name)] += t.size
                self._trace(f"accept {run_id} {name} {self._trace_counts[(run_id, name)]}")

        self._submit(fill)


    def add_event(self, run_id: int, t_s: float | None, kind: str, detail: dict | None = None,
                  source: str = "run") -> None:
        self._submit(lambda b: b.events.append((run_id, t_s, kind, detail, source)))

    def add_rdf(self, run_id: int, t_s: float, r, g) -> None:
        r = np.asarray(r, dtype=_F8)
        g = np.asarray(g, dtype=_F8)
        self._submit(lambda b: b.rdf.append((run_id, float(t_s), r, g)))

    def add_frame(self, run_id: int, k: int, t_s: float, path: str) -> None:
        self._submit(lambda b: b.frames.append((run_id, int(k), float(t_s), str(path))))

    def update_run_batched(self, run_id: int, **values) -> None:
        """Queue column updates of a run (progress, τ_m, escape count); later values win."""
        self._submit(lambda b: b.run_updates[run_id].update(values))

    # -- immediate writes ---------------------------------------------------------------------------

    def _bump(self) -> None:
        with self._cond:
            self.generation += 1
            self._cond.notify_all()

    def create_runs(self, rows: list[dict]) -> list[Run]:
        """Insert runs in one transaction; ``rows[i]["linked_to"] = j`` links run i and run j."""
        with Session(self.engine, expire_on_commit=False) as s, s.begin():
            runs = []
            for row in rows:
                values = {k: v for k, v in row.items() if k != "linked_to"}
                run = Run(created_at=utcnow(), tau_m_censored=False, n_escaped=0, **values)
                s.add(run)
                runs.append(run)
            s.flush()
            for i, row in enumerate(rows):
                j = row.get("linked_to")
                if j is not None:
                    runs[i].linked_run_id = runs[j].id
                    runs[j].linked_run_id = runs[i].id
        self._bump()
        return runs

    def set_run(self, run_id: int, *, flush_first: bool = True, **values) -> None:
        """Update a run now. With ``flush_first`` the pending batch is committed before, so a status
        that says "over" is never visible before the data that came before it."""
        if flush_first:
            self.flush()
        with Session(self.engine) as s, s.begin():
            s.execute(update(Run).where(Run.id == run_id).values(**values))
        self._bump()

    def add_event_now(self, run_id: int, t_s: float | None, kind: str, detail: dict | None,
                      source: str) -> Event:
        with Session(self.engine, expire_on_commit=False) as s, s.begin():
            ev = Event(run_id=run_id, t_s=t_s, kind=kind, detail=detail, source=source,
                       created_at=utcnow())
            s.add(ev)
        self._bump()
        return ev

    def save_fit(self, selection: dict, result: dict) -> None:
        from server.tables import Fit

        with Session(self.engine) as s, s.begin():
            s.add(Fit(created_at=utcnow(), selection=selection, result=result))

    # -- reads --------------------------------------------------------------------------------------

    def get_run(self, run_id: int) -> Run | None:
        with Session(self.engine, expire_on_commit=False) as s:
            return s.get(Run, run_id)

    def list_runs(self, *, kind=None, status=None, gamma_f_min=None, gamma_f_max=None, model=None,
                  lattice=None, limit: int | None = 50, offset: int = 0) -> tuple[list[Run], int]:
        q = select(Run)
        if kind is not None:
            q = q.where(Run.kind == kind)
        if status is not None:
            q = q.where(Run.status == status)
        if gamma_f_min is not None:
            q = q.where(Run.gamma_f >= gamma_f_min)
        if gamma_f_max is not None:
            q = q.where(Run.gamma_f <= gamma_f_max)
        if model is not None:
            q = q.where(Run.model == model)
        if lattice is not None:
            q = q.where(Run.lattice == lattice)
        with Session(self.engine, expire_on_commit=False) as s:
            total = s.scalar(select(func.count()).select_from(q.subquery()))
            page = q.order_by(Run.id.desc()).offset(offset)
            if limit is not None:
                page = page.limit(limit)
            return list(s.scalars(page)), int(total or 0)

    def read_series(self, run_id: int, name: str, since: int = 0, max_chunks: int | None = None
                    ) -> SeriesSlice:
        q = (select(SeriesChunk.id, SeriesChunk.t, SeriesChunk.v, SeriesChunk.sigma)
             .where(SeriesChunk.run_id == run_id, SeriesChunk.name == name, SeriesChunk.id > since)
             .order_by(SeriesChunk.id))
        if max_chunks is not None:
            q = q.limit(max_chunks)
        with Session(self.engine) as s:
            rows = s.execute(q).all()
        if not rows:
            empty = np.empty(0)
            return SeriesSlice(name, empty, empty, None, since)
        # by position: a Row's .t is its tuple, not the column
        ts = [unpack(r[1]) for r in rows]
        t = np.concatenate(ts)
        v = np.concatenate([unpack(r[2]) for r in rows])
        sigma = None
        if any(r[3] is not None for r in rows):
            sigma = np.concatenate([unpack(r[3]) if r[3] is not None else np.full(len(tt), np.nan)
                                    for r, tt in zip(rows, ts, strict=True)])
        return SeriesSlice(name, t, v, sigma, rows[-1][0])

    def new_chunks(self, run_id: int, since: int, limit: int = 500) -> list:
        """Chunks of every series of a run newer than ``since`` (for the stream), oldest first."""
        q = (select(SeriesChunk).where(SeriesChunk.run_id == run_id, SeriesChunk.id > since)
             .order_by(SeriesChunk.id).limit(limit))
        with Session(self.engine, expire_on_commit=False) as s:
            return list(s.scalars(q))

    def count_samples(self, run_id: int, name: str) -> int:
        with Session(self.engine) as s:
            return int(s.scalar(select(func.coalesce(func.sum(SeriesChunk.n), 0)).where(
                SeriesChunk.run_id == run_id, SeriesChunk.name == name)) or 0)

    def last_sample(self, run_id: int, name: str) -> tuple[float, float] | None:
        """The newest (t, value) of a run's series, from its newest chunk; None before the first."""
        q = (select(SeriesChunk.t, SeriesChunk.v)
             .where(SeriesChunk.run_id == run_id, SeriesChunk.name == name)
             .order_by(SeriesChunk.id.desc()).limit(1))
        with Session(self.engine) as s:
            row = s.execute(q).first()
        if row is None:
            return None
        return float(unpack(row[0])[-1]), float(unpack(row[1])[-1])

    def series_span(self, run_id: int) -> tuple[float, float] | None:
        """The earliest and the latest time (s from the quench) of any series of a run; None before its
        first sample."""
        q = select(func.min(SeriesChunk.t_first), func.max(SeriesChunk.t_last)).where(
            SeriesChunk.run_id == run_id)
        with Session(self.engine) as s:
            first, last = s.execute(q).one()
        return None if first is None else (float(first), float(last))

    def series_names(self, run_id: int) -> list[str]:
        with Session(self.engine) as s:
            return list(s.scalars(select(SeriesChunk.name).where(SeriesChunk.run_id == run_id)
                                  .distinct()))

    def read_events(self, run_id: int, since: int = 0, limit: int | None = None) -> list[Event]:
        q = select(Event).where(Event.run_id == run_id, Event.id > since).order_by(Event.id)
        if limit is not None:
            q = q.limit(limit)
        with Session(self.engine, expire_on_commit=False) as s:
            return list(s.scalars(q))

    def read_rdf(self, run_id: int, since: int = 0, limit: int | None = None) -> list[RdfSnapshot]:
        q = select(RdfSnapshot).where(RdfSnapshot.run_id == run_id, RdfSnapshot.id > since
                                      ).order_by(RdfSnapshot.id)
        if limit is not None:
            q = q.limit(limit)
        with Session(self.engine, expire_on_commit=False) as s:
            return list(s.scalars(q))

    def read_frames(self, run_id: int, since: int = 0, limit: int | None = None) -> list[FrameRef]:
        q = select(FrameRef).where(FrameRef.run_id == run_id, FrameRef.id > since).order_by(FrameRef.id)
        if limit is not None:
            q = q.limit(limit)
        with Session(self.engine, expire_on_commit=False) as s:
            return list(s.scalars(q))

    def get_frame(self, run_id: int, k: int) -> FrameRef | None:
        with Session(self.engine, expire_on_commit=False) as s:
            return s.scalars(select(FrameRef).where(FrameRef.run_id == run_id, FrameRef.k == k)).first()
