"""Γ_f sweeps: many independent twin quenches run as Dask tasks, each stored as it completes.

A sweep is a grid of Γ_f values times a number of realizations (seeds) at one lattice size, model,
preset, duration and material set. Usage::

    spec = SweepSpec(gamma_f=parse_gamma_f("3.3:4.5:0.15"), realizations=5, lattice=16)
    with Store(engine) as store, sweep_client() as client:     # LocalCluster, one worker per core
        outcome = run_sweep(store, spec, data_dir, client)

**Storage.** Every run of a sweep is an ordinary twin run of the service's store (table ``runs``, kind
``twin``), created ``queued`` when the sweep is planned, so the dashboards and ``/api/fits`` see them.
Its membership is a ``sweep`` event (source ``sweep``, ``detail``: ``{sweep, realization, spec}``),
which is how a later start finds the runs again. A run's data (Φ_s and N_c series, escape and melting
events, g(r) snapshots, frame references) is written by the client as it comes: about once a second the
task's progress message carries what the twin produced since the last one, so a running run shows its
series and escapes on the run page and in ``sweep --list``. The task's result carries everything again;
the client stores from it what no message brought (the tail, or a part after a lost message), every
item once and in order, and then τ_m and the final status.

**Resuming.** Started again with the same spec (or ``resume_sweep(name)``), a sweep skips the runs that
are ``completed`` (and ``failed`` ones, which would fail the same way: the engine is deterministic),
and reruns the others. A run whose checkpoint file exists continues from it
(:func:`server.twin_worker.run_twin` with ``resume``): the engine restores its state, and the frames
the checkpoint had written are replayed through the observables, so the stored series and events are
those of the whole trajectory in the run's frame file, every frame once — and, since the engine
continues the identical trajectory, those of an uninterrupted run of the same seed
(tests/test_sweep_dask.py checks both). What the run stored before its stop is deleted first.

**Carrying a sweep.** A long run's frame file grows by ~1.4 MB per simulated second at 30 × 30, its
checkpoint stays ~0.2 MB. To continue a stopped sweep on another machine (or in a later session), copy
the data folder's ``shakelab.db`` and ``sweeps/<name>/*.checkpoint`` without the frame files: every
checkpoint also holds the escape tracker's and the melting detector's state, so the run continues from
it (:func:`server.twin_worker.resume_point`, mode ``state``), keeping what it had stored up to the
checkpoint's last frame (anything later, from a task killed outright, is trimmed first) and writing no
frames after it. :func:`carry_sweep` (``shakelab sweep --carry NAME --to DIR``) makes that copy. A
checkpoint written before the observers' state was saved with it cannot continue without its frame
file: its run is marked ``failed`` with a message, keeping its data. When copies of one sweep go on in
several stores (one run each, side by side), ``only`` (``--runs``) names the runs each continues; the
others it leaves as they are.

**Tasks.** A task runs :func:`server.twin_worker.run_twin` (the same code as a service twin run) with
numba limited to ``threads`` threads (default 1: one worker per core, one thread each). Frame files and
checkpoints live under ``<data dir>/sweeps/<name>/``; a remote cluster (``--scheduler``) needs that
folder on a file system its workers share. Progress and data travel as worker events (topic
``shakelab-sweep``) to the client's progress bar, each run's ``progress`` column and the store.

**Stopping.** :meth:`SweepControl.stop` (SIGTERM or Ctrl-C on the command line, the REST stop) sets
a Dask ``Event``; the tasks see it within ~0.3 s, write a checkpoint and return; their runs become
``interrupted``, keeping what they reached, with an error saying they are resumable. A worker killed
outright loses at most the last checkpoint interval (1 s of simulated time, the engine's default).

Units: SI; Γ dimensionless; durations in s of simulated time after the quench.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import re
import threading
import time
from collections import defaultdict
from collections.abc import Collection
from dataclasses import asdict, dataclass, field
from pathlib import Path

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from drivers.protocol import QuenchProtocol
from server.database import utcnow
from server.guards import brief
from server.schemas import (
    DURATION_MAX_S,
    ESCAPES_STOP_MAX,
    F_MAX_HZ,
    F_MIN_HZ,
    LATTICE_MAX,
    LATTICE_MIN,
    MARGIN_DEFAULT,
    MARGIN_MAX,
    SWEEP_NAME_PATTERN,
    TWIN_GAMMA_MAX,
)
from server.store import Store, pack, unpack
from server.tables import Event, FrameRef, RdfSnapshot, Run, SeriesChunk
from server.twin_worker import resume_point

log = logging.getLogger("shakelab.sweep")

PROGRESS_TOPIC = "shakelab-sweep"
"""Worker-event topic of the tasks' progress messages."""

FRAME_INTERVAL_S = 1.0 / 30.0
"""Frame interval of sweep runs, s: the study's camera rate, as for the service's twin runs."""

MAX_POINTS = 2000
"""Most runs one sweep may plan (a typo in a range should not create a million runs)."""

STOP_POLL_S = 0.25
"""How often a task asks the scheduler whether the sweep was stopped, s of wall time."""

SKIPPED_STATUSES = ("completed", "failed")
RESUMED_NOTE = "resumed from its checkpoint at t = "  # a resumed run's note; then the time in s
STOPPED_NOTE = "stopped at t = "  # a part of a run that the sweep stopped; then "T s after W s of wall time"
RESUMED_FROM_STATE = (", without its frame file: the observers' state came from the checkpoint, "
                      "and no frames were written after it")

STOP_WAIT_S = 60.0
"""How long a stopped sweep waits for its tasks to checkpoint and return, s."""


class SweepError(ValueError):
    """A sweep that cannot be planned or run; the message names the value and what is allowed."""


# ------------------------------------------------------------------ the grid -------------------------


def parse_gamma_f(text: str) -> tuple[float, ...]:
    """Γ_f values from ``start:stop:step`` (stop included when it lies on the grid) or ``a,b,c``.

    >>> parse_gamma_f("3.3:3.6:0.15")
    (3.3, 3.45, 3.6)
    """
    text = str(text).strip()
    if not text:
        raise SweepError("gamma_f: empty; give start:stop:step (e.g. 3.3:4.5:0.15) or a list a,b,c")
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) != 3:
                raise SweepError(f"gamma_f={brief(text)}: a range is start:stop:step, three numbers")
            start, stop, step = parts
            if not all(math.isfinite(v) for v in parts):
                raise SweepError(f"gamma_f={brief(text)}: start, stop and step must be finite numbers")
            if step <= 0:
                raise SweepError(f"gamma_f={brief(text)}: step must be > 0")
            if stop < start:
                raise SweepError(f"gamma_f={brief(text)}: stop must not be below start")
            count = int(math.floor((stop - start) / step + 1e-9)) + 1
            if count > MAX_POINTS:
                raise SweepError(f"gamma_f={brief(text)}: {count} values; at most {MAX_POINTS}")
            values = [start + i * step for i in range(count)]
        else:
            values = [float(p) for p in text.split(",") if p.strip()]
    except ValueError as exc:
        if isinstance(exc, SweepError):
            raise
        raise SweepError(f"gamma_f={brief(text)}: not numbers; give start:stop:step or a list a,b,c"
                         ) from None
    return check_gamma_f(values)


def check_gamma_f(values) -> tuple[float, ...]:
    """Γ_f values rounded to 1e-9 (so that 3.3 + 2·0.15 is the 3.6 a user typed), sorted, distinct."""
    out = sorted({round(float(v), 9) for v in values})
    if not out:
        raise SweepError("gamma_f: no values; give at least one Γ_f")
    bad = [v for v in out if not (math.isfinite(v) and 0.0 < v <= TWIN_GAMMA_MAX)]
    if bad:
        raise SweepError(f"gamma_f: {bad[:5]} outside the allowed 0 < Γ_f ≤ {TWIN_GAMMA_MAX:g}")
    return tuple(out)


def check_materials(materials: dict) -> dict:
    """``materials`` (overrides of twin.scene.Materials fields) as a dict, or SweepError: an unknown
    field names the allowed ones, a value Materials refuses gives its own message."""
    materials = dict(materials or {})
    if materials:
        from twin.scene import Materials

        known = set(Materials.__dataclass_fields__)
        unknown = sorted(set(materials) - known)
        if unknown:
            raise SweepError(f"materials: {unknown} are not fields of twin.scene.Materials; allowed: "
                             f"{', '.join(sorted(known))}")
        try:
            Materials(**materials)
        except (TypeError, ValueError, OverflowError) as exc:
            raise SweepError(f"materials: {exc}") from None
    return materials


def resolve_materials(engine, materials: dict | None, set_name: str | None) -> dict:
    """The materials of a run or sweep request: the named material set's fields (``shakelab calibrate
    --save-as``), if any, with ``materials`` overriding them, checked (:func:`check_materials`).
    Raises SweepError: ``material_set: …`` naming the known sets, or ``materials: …``."""
    out = dict(materials or {})
    if set_name is not None:
        from server.calibrate import CalibrationError, material_set

        try:
            out = {**material_set(engine, set_name), **out}
        except CalibrationError as exc:
            raise SweepError(f"material_set: {exc}") from None
    return check_materials(out)


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs. Everything but ``gamma_f`` and ``realizations`` is the sweep's identity:
    its name defaults to a hash of it, so the same command finds the same sweep again and a sweep can
    grow by more Γ_f or realizations.

    gamma_f            Γ_f values
    realizations       runs per Γ_f (1 … 100), each from its own seed
    lattice            cubes per side
    model              "spherocube" or "wireframe"
    preset             the twin's accuracy preset (recorded; the twin's defaults until presets exist)
    duration_s         simulated time after the quench, s
    f_hz               shaking frequency after the quench, Hz (the study's simulations: 60)
    gamma0, f0_hz, prep_s  preparation before the quench (prep_s = 0: the run starts at Γ_f)
    seed               base seed; run seeds are derived from (seed, Γ_f, realization)
    materials          overrides of twin.scene.Materials fields (a calibration's contact parameters)
    stop_when_melted   end each run once its τ_m is confirmed (Φ_s ≤ 0.2 held 2 s) instead of running
                       the whole duration: near Γ_c most of a long run comes after the melting
    after_melted_s     with stop_when_melted: go on this long after τ_m's confirmation, s (default 0), to
                       see the liquid settle (twin.reference.settling times when Φ_s reaches its level)
    stop_after_escapes end each run at its k-th escape (0: never): a run that measures only the first
                       escapes τ_1 … τ_k (a calibration's first stage) has nothing more to say after it
    margin             λ / d, the box's slack: the box is N d + λ wide (the study: 0.3 at N = 30, which fills
                       98 % of the floor; the same λ fills only 96 % at N = 16, 0.16 d fills 98 %)
    name               the sweep's name; None: derived from the identity
    """

    gamma_f: tuple[float, ...]
    realizations: int = 5
    lattice: int = 16
    model: str = "spherocube"
    preset: str = "standard"
    duration_s: float = 220.0
    f_hz: float = 60.0
    gamma0: float = 1.68
    f0_hz: float = 125.0
    prep_s: float = 0.0
    seed: int = 0
    materials: dict = field(default_factory=dict)
    stop_when_melted: bool = False
    after_melted_s: float = 0.0
    stop_after_escapes: int = 0
    margin: float = MARGIN_DEFAULT
    name: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "gamma_f", check_gamma_f(self.gamma_f))
        object.__setattr__(self, "materials", dict(self.materials or {}))
        if not (isinstance(self.realizations, int) and 1 <= self.realizations <= 100):
            raise SweepError(f"realizations={self.realizations!r}: allowed 1 … 100")
        if len(self.gamma_f) * self.realizations > MAX_POINTS:
            raise SweepError(f"{len(self.gamma_f)} Γ_f × {self.realizations} realizations: at most "
                             f"{MAX_POINTS} runs per sweep")
        if not (isinstance(self.lattice, int) and LATTICE_MIN <= self.lattice <= LATTICE_MAX):
            raise SweepError(f"lattice={self.lattice!r}: allowed {LATTICE_MIN} … {LATTICE_MAX} cubes "
                             "per side")
        from twin.shapes import MODELS

        if self.model not in MODELS:
            raise SweepError(f"model={self.model!r}: allowed {', '.join(MODELS)}")
        from server.schemas import twin_presets

        if self.preset not in twin_presets():
            raise SweepError(f"preset={self.preset!r}: allowed {', '.join(twin_presets())}")
        if not (math.isfinite(self.duration_s) and 0 < self.duration_s <= DURATION_MAX_S):
            raise SweepError(f"duration={self.duration_s!r}: allowed 0 < duration ≤ {DURATION_MAX_S:g} s")
        for name in ("f_hz", "f0_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and F_MIN_HZ <= v <= F_MAX_HZ):
                raise SweepError(f"{name}={v!r}: allowed {F_MIN_HZ:g} … {F_MAX_HZ:g} Hz")
        if not (math.isfinite(self.gamma0) and 0 <= self.gamma0 <= TWIN_GAMMA_MAX):
            raise SweepError(f"gamma0={self.gamma0!r}: allowed 0 … {TWIN_GAMMA_MAX:g}")
        if not (math.isfinite(self.prep_s) and 0 <= self.prep_s <= 600):
            raise SweepError(f"prep_s={self.prep_s!r}: allowed 0 … 600 s")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**31):
            raise SweepError(f"seed={self.seed!r}: allowed 0 … 2³¹−1")
        check_materials(self.materials)
        if not isinstance(self.stop_when_melted, bool):
            raise SweepError(f"stop_when_melted={self.stop_when_melted!r}: allowed true or false")
        if not (isinstance(self.after_melted_s, (int, float)) and math.isfinite(self.after_melted_s)
                and 0 <= self.after_melted_s <= DURATION_MAX_S):
            raise SweepError(f"after_melted_s={self.after_melted_s!r}: allowed 0 … {DURATION_MAX_S:g} s")
        if self.after_melted_s and not self.stop_when_melted:
            raise SweepError(f"after_melted_s={self.after_melted_s!r}: only with stop_when_melted (a run "
                             "without it goes on to its duration anyway)")
        object.__setattr__(self, "after_melted_s", float(self.after_melted_s))
        if not (isinstance(self.stop_after_escapes, int) and not isinstance(self.stop_after_escapes, bool)
                and 0 <= self.stop_after_escapes <= ESCAPES_STOP_MAX):
            raise SweepError(f"stop_after_escapes={self.stop_after_escapes!r}: allowed 0 (never) … "
                             f"{ESCAPES_STOP_MAX} escapes")
        if not (isinstance(self.margin, (int, float)) and math.isfinite(self.margin)
                and 0 <= self.margin <= MARGIN_MAX):
            raise SweepError(f"margin={self.margin!r}: allowed 0 … {MARGIN_MAX:g} (λ / d, the box's slack)")
        object.__setattr__(self, "margin", float(self.margin))
        from twin.scene import Scene

        try:
            Scene(lattice=(self.lattice, self.lattice), margin=self.margin)
        except ValueError as exc:  # a box too tight for the study's lattice spacing
            raise SweepError(f"margin={self.margin!r}: {exc}") from None
        if self.name is not None and not _valid_name(self.name):
            raise SweepError(f"name={self.name!r}: 1 … 64 characters of ASCII "
                             "letters, digits, '-', '_', '.', not beginning with '.'")

    def identity(self) -> dict:
        """The fields that define the sweep (JSON-able; stored with every run)."""
        out = asdict(self)
        for k in ("gamma_f", "realizations", "name"):
            out.pop(k)
        out["materials"] = dict(sorted(self.materials.items()))
        # absent at their defaults, so sweeps stored before they existed keep their identity
        if not self.stop_when_melted:
            out.pop("stop_when_melted")
        if not self.after_melted_s:
            out.pop("after_melted_s")
        if not self.stop_after_escapes:
            out.pop("stop_after_escapes")
        if self.margin == MARGIN_DEFAULT:
            out.pop("margin")
        return out

    @property
    def sweep_name(self) -> str:
        if self.name:
            return self.name
        blob = json.dumps(self.identity(), sort_keys=True).encode()
        return f"sweep-{hashlib.sha1(blob).hexdigest()[:10]}"

    def protocol(self, gamma_f: float) -> QuenchProtocol:
        return QuenchProtocol.quench(self.gamma0, gamma_f, self.f0_hz, self.f_hz, self.prep_s,
                                     self.duration_s)

    def run_seed(self, gamma_f: float, realization: int) -> int:
        """The seed of one run: distinct for every (Γ_f, realization), the same at every start."""
        blob = f"{self.seed}:{gamma_f:.9f}:{realization}".encode()
        return int.from_bytes(hashlib.sha1(blob).digest()[:4], "little") & 0x7FFFFFFF

    def points(self) -> list[tuple[float, int]]:
        return [(g, r) for g in self.gamma_f for r in range(self.realizations)]


def _valid_name(name: str) -> bool:
    return len(name) <= 64 and re.fullmatch(SWEEP_NAME_PATTERN, name) is not None


# ------------------------------------------------------------------ planning ------------------------


@dataclass
class PlannedRun:
    """One run of a sweep as the store holds it."""

    run_id: int
    gamma_f: float
    realization: int
    seed: int
    status: str


def sweep_runs(store: Store, name: str) -> list[tuple[Run, dict]]:
    """The runs of sweep ``name`` with their ``sweep`` event detail, oldest first."""
    q = select(Event).where(Event.kind == "sweep", Event.source == "sweep").order_by(Event.id)
    with Session(store.engine, expire_on_commit=False) as s:
        events = [e for e in s.scalars(q) if (e.detail or {}).get("sweep") == name]
        runs = {r.id: r for r in s.scalars(select(Run).where(Run.id.in_([e.run_id for e in events])))}
    return [(runs[e.run_id], e.detail) for e in events if e.run_id in runs]


def sweep_names(store: Store) -> list[str]:
    """Names of every sweep in the store, in the order they were first planned."""
    q = select(Event.detail).where(Event.kind == "sweep", Event.source == "sweep").order_by(Event.id)
    seen: dict[str, None] = {}
    with Session(store.engine) as s:
        for detail in s.scalars(q):
            if detail and detail.get("sweep"):
                seen.setdefault(detail["sweep"], None)
    return list(seen)


def plan_sweep(store: Store, spec: SweepSpec, *, grow: bool = True) -> list[PlannedRun]:
    """Create the runs of ``spec`` that the store does not hold yet; return all of its runs.

    grow   False: create nothing, return the stored runs among ``spec``'s points — a resume continues
           what was planned; ``stored_spec``'s grid (every Γ_f × the most realizations) would otherwise
           add runs to a sweep whose Γ_f have uneven realizations

    Raises SweepError when a sweep of this name exists with another identity (lattice, duration, …)."""
    name = spec.sweep_name
    ident = spec.identity()
    existing = sweep_runs(store, name)
    for _, detail in existing[:1]:
        if detail.get("spec") != ident:
            raise SweepError(f"sweep {name!r} exists with other parameters "
                             f"({_diff(detail.get('spec'), ident)}); choose another --name or repeat "
                             "the sweep's own parameters")
    have = {(round(r.gamma_f, 9), d["realization"]): r for r, d in existing}
    missing = [(g, k) for g, k in spec.points() if (g, k) not in have] if grow else []
    if missing:
        rows = []
        for g, k in missing:
            proto = spec.protocol(g).to_dict()
            proto["label"] = f"sweep {name}"
            rows.append(dict(kind="twin", role="twin", status="queued", gamma0=spec.gamma0, gamma_f=g,
                             f0_hz=spec.f0_hz, f_hz=spec.f_hz, prep_s=spec.prep_s, duration=spec.duration_s,
                             lattice=spec.lattice, model=spec.model, preset=spec.preset,
                             seed=spec.run_seed(g, k), protocol=proto, materials=spec.materials or None))
        # runs and their membership in one transaction: a crash leaves no run outside its sweep
        with Session(store.engine, expire_on_commit=False) as s, s.begin():
            runs = [Run(created_at=utcnow(), tau_m_censored=False, n_escaped=0, **row) for row in rows]
            s.add_all(runs)
            s.flush()
            for run, (_, k) in zip(runs, missing, strict=True):
                s.add(Event(run_id=run.id, t_s=None, kind="sweep", source="sweep", created_at=utcnow(),
                            detail={"sweep": name, "realization": k, "spec": ident}))
        for run, (g, k) in zip(runs, missing, strict=True):
            have[(g, k)] = run
    wanted = set(spec.points())
    out = [PlannedRun(r.id, round(r.gamma_f, 9), k, r.seed, r.status) for (g, k), r in have.items()
           if (g, k) in wanted]
    return sorted(out, key=lambda p: (p.gamma_f, p.realization))


def stored_spec(store: Store, name: str) -> SweepSpec:
    """The spec of an existing sweep: its identity plus every Γ_f and realization planned so far."""
    runs = sweep_runs(store, name)
    if not runs:
        known = sweep_names(store)
        raise SweepError(f"no sweep named {name!r}; known: {', '.join(known) if known else 'none'}")
    ident = dict(runs[0][1]["spec"])
    gammas = sorted({round(r.gamma_f, 9) for r, _ in runs})
    reals = max(d["realization"] for _, d in runs) + 1
    return SweepSpec(gamma_f=tuple(gammas), realizations=reals, name=name, **ident)


def _diff(old: dict | None, new: dict, new_is: str = "asked") -> str:
    old = old or {}
    keys = sorted(set(old) | set(new))
    return ", ".join(f"{k}: {old.get(k)!r} here, {new.get(k)!r} {new_is}" for k in keys
                     if old.get(k) != new.get(k))


def trim_run_data(store: Store, run_id: int, t_s: float | None, frames: int) -> None:
    """Delete what a run recorded after the last frame its checkpoint had observed (at ``t_s``, s; its
    ``frames`` frames), for a run that resumes from its observers' state and keeps what it stored
    before: a task killed outright may have stored up to a checkpoint interval more, which the resumed
    run computes and sends again. Events without a time (membership, preset, notes) stay."""
    cut = -math.inf if t_s is None else float(t_s)
    store.flush()
    with Session(store.engine) as s, s.begin():
        s.execute(delete(SeriesChunk).where(SeriesChunk.run_id == run_id, SeriesChunk.t_first > cut))
        for chunk in s.scalars(select(SeriesChunk).where(SeriesChunk.run_id == run_id,
                                                         SeriesChunk.t_last > cut)):
            t = unpack(chunk.t)
            keep = t <= cut
            chunk.t, chunk.v = pack(t[keep]), pack(unpack(chunk.v)[keep])
            if chunk.sigma is not None:
                chunk.sigma = pack(unpack(chunk.sigma)[keep])
            chunk.n, chunk.t_last = int(keep.sum()), float(t[keep][-1])
        s.execute(delete(Event).where(Event.run_id == run_id, Event.t_s > cut))
        # a melting confirmed after the cut is confirmed again by the resumed detector
        for ev in s.scalars(select(Event).where(Event.run_id == run_id, Event.kind == "melted")):
            if (ev.detail or {}).get("confirmed_at_s", -math.inf) > cut:
                s.delete(ev)
        s.execute(delete(RdfSnapshot).where(RdfSnapshot.run_id == run_id, RdfSnapshot.t_s > cut))
        s.execute(delete(FrameRef).where(FrameRef.run_id == run_id, FrameRef.k >= frames))


def stored_escapes(store: Store, run_id: int) -> int:
    """Escape events the store holds for a run."""
    store.flush()
    with Session(store.engine) as s:
        return int(s.scalar(select(func.count()).select_from(Event).where(
            Event.run_id == run_id, Event.kind == "cube_escaped")))


def clear_run_data(store: Store, run_id: int, keep_notes: bool = False) -> None:
    """Delete what a run recorded (series, events other than its ``sweep`` membership, g(r), frame
    references), so that a rerun or a resumed run is stored exactly once. ``keep_notes`` keeps the
    sweep's notes (where earlier parts of a resumed run stopped and resumed, and their wall times)."""
    store.flush()
    events = [Event.run_id == run_id, Event.kind != "sweep"]
    if keep_notes:
        events.append(~((Event.kind == "note") & (Event.source == "sweep")))
    with Session(store.engine) as s, s.begin():
        s.execute(delete(SeriesChunk).where(SeriesChunk.run_id == run_id))
        s.execute(delete(Event).where(*events))
        s.execute(delete(RdfSnapshot).where(RdfSnapshot.run_id == run_id))
        s.execute(delete(FrameRef).where(FrameRef.run_id == run_id))


# ------------------------------------------------------------------ one task ------------------------


def run_files(data_dir: str | os.PathLike, name: str, run_id: int) -> tuple[Path, Path]:
    """(frame file, checkpoint file) of a sweep run."""
    folder = Path(data_dir) / "sweeps" / name
    return folder / f"run-{run_id}.frames", folder / f"run-{run_id}.checkpoint"


def task_spec(spec: SweepSpec, run: PlannedRun, data_dir, *, threads: int = 1) -> dict:
    """What :func:`run_point` needs (the keys of :func:`server.twin_worker.run_twin` and a few more)."""
    frames, checkpoint = run_files(data_dir, spec.sweep_name, run.run_id)
    frames.parent.mkdir(parents=True, exist_ok=True)
    return {"run_id": run.run_id, "sweep": spec.sweep_name, "protocol": spec.protocol(run.gamma_f).to_dict(),
            "lattice": spec.lattice, "model": spec.model, "preset": spec.preset, "seed": run.seed,
            "frame_interval_s": FRAME_INTERVAL_S, "frames_path": str(frames),
            "checkpoint_path": str(checkpoint), "resume": True, "materials": spec.materials,
            "numba_cache_dir": os.environ.get("NUMBA_CACHE_DIR"), "rdf_every": 10, "threads": threads,
            "t_end_s": spec.duration_s, "stop_when_melted": spec.stop_when_melted,
            "after_melted_s": spec.after_melted_s, "stop_after_escapes": spec.stop_after_escapes,
            "margin": spec.margin}


_PART_OF = {"event": "events", "rdf": "rdf", "frame": "frames"}
"""The part of a run's data (below) that run_twin's message of each kind adds to."""


class _Collector:
    """The ``out`` queue of run_twin inside a task: keeps what the store needs and, about once a second,
    publishes the progress with what was collected since the last message, so that the sweep stores a
    running run's data as it comes (the run page follows it live)."""

    def __init__(self, spec: dict, publish):
        self.spec = spec
        self.publish = publish
        self.parts: dict[str, list] = defaultdict(list)
        """"samples:<name>" → [(t, v)], "events" → [(t_s, kind, detail)], "rdf" → [(t_s, r, g)],
        "frames" → [(k, t_s)], each in the order the twin produced it."""
        self.done: tuple | None = None
        self.progress: dict | None = None
        self._last_sent = 0.0
        self._sent: dict[str, int] = {}
        self._first: tuple[float, float] | None = None  # (t_s, wall s) of the first progress report

    def put(self, msg: tuple) -> None:
        kind = msg[0]
        if kind == "samples":
            self.parts[f"samples:{msg[1]}"].extend(zip(msg[2], msg[3], strict=True))
        elif kind in _PART_OF:
            self.parts[_PART_OF[kind]].append(msg[1:])
        elif kind == "compiling":  # the worker compiles the kernels first: no simulated time yet
            if self.publish is not None:
                self.publish({"run_id": self.spec["run_id"], "sweep": self.spec["sweep"], "t_s": None,
                              "message": msg[1], "compiling": True})
        elif kind == "progress":
            _, t_s, t_end_s, rtf = msg
            now = time.monotonic()
            if self._first is None:
                self._first = (t_s, now)
            # the rate since the first report, so that a compilation before it is not in the ETA
            t_a, wall_a = self._first
            if now - wall_a > 0.5 and t_s > t_a:
                rtf = (t_s - t_a) / (now - wall_a)
            self.progress = {"t_s": t_s, "t_end_s": t_end_s, "rtf": rtf,
                             "eta_s": (t_end_s - t_s) / rtf if rtf > 0 and t_s > t_a else None}
            if self.publish is not None and (now - self._last_sent >= 1.0 or t_s >= t_end_s):
                self._last_sent = now
                self.publish({"run_id": self.spec["run_id"], "sweep": self.spec["sweep"], **self.progress,
                              "data": self._unsent()})
        elif kind == "done":
            self.done = msg

    def _unsent(self) -> dict:
        """{part: [index of its first item, items]} of what no message has carried yet."""
        data = {}
        for part, items in self.parts.items():
            start = self._sent.get(part, 0)
            if len(items) > start:
                data[part] = [start, items[start:]]
                self._sent[part] = len(items)
        return data

    def result(self) -> dict:
        status, error, tau = self.done[1:] if self.done else ("failed", "the twin returned no result", None)
        return {"run_id": self.spec["run_id"], "status": status, "error": error, "tau_m": tau,
                "parts": dict(self.parts), "frames_path": self.spec["frames_path"],
                "progress": self.progress}


class _StopFlag:
    """``stop.is_set()`` for run_twin: the sweep's Dask Event, asked at most every STOP_POLL_S."""

    def __init__(self, event_name: str | None):
        self.name = event_name
        self._event = None
        self._checked = 0.0
        self._set = False

    def is_set(self) -> bool:
        if self.name is None or self._set:
            return self._set
        now = time.monotonic()
        if now - self._checked < STOP_POLL_S:
            return False
        self._checked = now
        try:
            if self._event is None:
                from distributed import Event as DaskEvent

                self._event = DaskEvent(self.name)
            self._set = bool(self._event.is_set())
        except Exception:  # noqa: BLE001 - no scheduler to ask (task run outside Dask): never stopped
            self.name = None
        return self._set


def run_point(spec: dict, stop_event: str | None = None) -> dict:
    """One sweep run, as a Dask task (or a plain call): the twin from its checkpoint when there is one,
    else from the start; returns what :func:`store_result` writes."""
    if spec.get("numba_cache_dir"):
        os.environ.setdefault("NUMBA_CACHE_DIR", spec["numba_cache_dir"])
    import numba

    from server.twin_worker import run_twin

    # one worker per core, one thread each: numba must not fan out over the cores of its neighbours
    numba.set_num_threads(max(1, min(int(spec.get("threads") or 1), numba.config.NUMBA_NUM_THREADS)))
    publish = None
    try:
        from distributed import get_worker

        worker = get_worker()

        def publish(msg: dict) -> None:
            worker.log_event(PROGRESS_TOPIC, msg)
    except (ImportError, ValueError):
        pass  # not inside a Dask worker
    out = _Collector(spec, publish)
    resumed_from = checkpoint_time(Path(spec["checkpoint_path"])) if spec.get("resume") else None
    point = resume_point(spec["checkpoint_path"], spec["frames_path"]) if resumed_from is not None else None
    if publish is not None:
        publish({"run_id": spec["run_id"], "sweep": spec["sweep"], "t_s": None, "t_end_s": spec["t_end_s"],
                 "started": True})
    run_twin(spec, out, _StopFlag(stop_event))
    result = out.result()
    result["resumed_from_s"] = resumed_from
    result["resumed_mode"] = point.mode if point is not None else None
    return result


# ------------------------------------------------------------------ storing -------------------------


def store_parts(store: Store, run_id: int, parts: dict, stored: dict[str, int], frames_path) -> int:
    """Store the items of ``parts`` ({part: [index of its first item, items]}, as a task publishes them)
    that ``stored`` (part → items stored so far; updated) does not hold yet; returns the number of
    escapes among them. A part that starts past what is stored (a message that never came) is left
    for the run's result, which carries everything, so every item is stored once and in order."""
    n_escaped = 0
    for part, (start, items) in parts.items():
        have = stored.get(part, 0)
        new = items[have - start:] if start <= have else []
        if not new:
            continue
        if part.startswith("samples:"):
            t, v = zip(*new, strict=True)
            store.append_samples(run_id, part.removeprefix("samples:"), t, v)
        elif part == "events":
            for t_s, kind, detail in new:
                store.add_event(run_id, t_s, kind, detail, "twin")
                n_escaped += kind == "cube_escaped"
        elif part == "rdf":
            for t_s, r, g in new:
                store.add_rdf(run_id, t_s, r, g)
        elif part == "frames":
            for k, t_s in new:
                store.add_frame(run_id, k, t_s, frames_path)
        stored[part] = have + len(new)
    return n_escaped


def store_result(store: Store, result: dict, stored: dict[str, int] | None = None) -> str:
    """Write a task's result to the store: what ``stored`` (part → items the sweep stored while the
    run went, see :func:`store_parts`) does not hold yet, and the run's final columns; returns the
    run's final status.

    A run the sweep stopped (``aborted`` by run_twin) keeps what it reached and becomes
    ``interrupted``; the next start clears it and resumes the run from its checkpoint."""
    run_id = result["run_id"]
    status = result["status"]
    progress = result.get("progress")
    parts = result.get("parts", {})
    store_parts(store, run_id, {part: [0, items] for part, items in parts.items()}, stored or {},
                result["frames_path"])
    if result.get("resumed_from_s") is not None:
        how = RESUMED_FROM_STATE if result.get("resumed_mode") == "state" else ""
        store.add_event(run_id, None, "note",
                        {"text": f"{RESUMED_NOTE}{result['resumed_from_s']:.4f} s{how}"}, "sweep")
    if status == "aborted":
        covered = (progress or {}).get("t_s")
        where = f" at t = {covered:.3f} s" if covered is not None else ""
        store.set_run(run_id, status="interrupted", ended_at=utcnow(), progress=progress,
                      error=f"the sweep was stopped{where}; start it again to resume from the checkpoint")
        run = store.get_run(run_id)
        if covered is not None and run.started_at is not None:  # the part's wall time, for the report
            wall = (run.ended_at - run.started_at).total_seconds()
            store.add_event(run_id, None, "note", {"text": f"{STOPPED_NOTE}{covered:.4f} s after {wall:.1f} "
                                                           "s of wall time"}, "sweep")
        return "interrupted"
    values = {"status": status, "error": result["error"], "ended_at": utcnow(),
              "n_escaped": stored_escapes(store, run_id),
              "frames_path": result["frames_path"]}
    if progress is not None:
        values["progress"] = progress
    tau = result.get("tau_m")
    if tau is not None:
        values.update(tau_m_s=tau["value_s"], tau_m_censored=bool(tau["censored"]),
                      tau_m_lower_s=tau["lower_bound_s"])
    store.set_run(run_id, **values)
    return status


# ------------------------------------------------------------------ the sweep -----------------------


@dataclass
class SweepOutcome:
    """What one start of a sweep did: run ids by what happened to them."""

    name: str
    planned: int
    skipped: list[int] = field(default_factory=list)
    resumed: list[int] = field(default_factory=list)
    busy: list[int] = field(default_factory=list)
    """Runs another process (a second start of the same sweep) is running now: left to it."""
    left: list[int] = field(default_factory=list)
    """Runs outside ``only``: not touched."""
    finished: dict[int, str] = field(default_factory=dict)
    wall_s: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


class SweepControl:
    """Stops a sweep that is running in another thread (the REST route, Ctrl-C)."""

    def __init__(self) -> None:
        self.stopped = threading.Event()
        self.event_name: str | None = None
        self._client = None

    def stop(self) -> None:
        self.stopped.set()
        if self._client is not None and self.event_name is not None:
            try:
                from distributed import Event as DaskEvent

                DaskEvent(self.event_name, client=self._client).set()
            except Exception:  # noqa: BLE001 - the cluster is gone already: nothing left to stop
                log.warning("sweep: could not reach the scheduler to stop the tasks")


def check_scheduler(scheduler: str | None) -> None:
    """Refuse a ``--scheduler`` that is not a Dask scheduler's address (None: a LocalCluster)."""
    if scheduler is not None and not scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
        raise SweepError(f"scheduler={scheduler!r}: give the scheduler's address, e.g. tcp://host:8786")


def skipped_statuses(retry_failed: bool) -> tuple[str, ...]:
    """The run states a sweep leaves alone when it resumes: completed, and failed unless retried."""
    return ("completed",) if retry_failed else SKIPPED_STATUSES


def sweep_client(scheduler: str | None = None, workers: int | None = None):
    """A Dask client: on ``scheduler`` (``tcp://host:port``), or on a LocalCluster with ``workers``
    processes (default: one per core), one thread each. Close it (``with``) to stop the cluster."""
    from distributed import Client, LocalCluster

    if scheduler:
        check_scheduler(scheduler)
        return Client(scheduler, timeout="20s")
    n = workers or os.cpu_count() or 1
    if not (isinstance(n, int) and 1 <= n <= 1024):
        raise SweepError(f"workers={workers!r}: allowed 1 … 1024 worker processes")
    # numba's thread count is limited in each task (run_point), not by NUMBA_NUM_THREADS: kernels
    # cached under another NUMBA_NUM_THREADS refuse to load with it
    env = {"NUMBA_CACHE_DIR": os.environ["NUMBA_CACHE_DIR"]} if os.environ.get("NUMBA_CACHE_DIR") else {}
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           env=env)
    client = Client(cluster)
    client._shakelab_cluster = cluster  # closed with the client (see close_client)
    return client


def close_client(client) -> None:
    cluster = getattr(client, "_shakelab_cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()


def run_sweep(store: Store, spec: SweepSpec, data_dir, client, *, progress: bool = True,
              control: SweepControl | None = None, retry_failed: bool = False,
              on_result=None, only: Collection[int] | None = None, grow: bool = True) -> SweepOutcome:
    """Plan ``spec`` (creating missing runs unless not ``grow``), then run every run not done yet on
    ``client``.

    progress       show a tqdm bar over the sweep's simulated seconds
    control        a SweepControl to stop the sweep from another thread
    retry_failed   rerun ``failed`` runs too (by default they are skipped, like completed ones)
    on_result      callback(run_id, status) after each run is stored
    only           run ids of the sweep to run; the others are left as they are (``left``), e.g. for
                   another store or machine that holds their checkpoints
    grow           False (a resume): run only the runs the store holds (``plan_sweep``)
    """

    t0 = time.perf_counter()
    name = spec.sweep_name
    planned = plan_sweep(store, spec, grow=grow)
    if only is not None:
        check_run_ids(name, planned, only)
    skip = skipped_statuses(retry_failed)
    outcome = SweepOutcome(name=name, planned=len(planned))
    todo = []
    locks = []
    for run in planned:
        if only is not None and run.run_id not in only:
            outcome.left.append(run.run_id)
            continue
        if run.status in skip:
            outcome.skipped.append(run.run_id)
            continue
        lock = _claim(data_dir, name, run.run_id)
        if lock is None:
            outcome.busy.append(run.run_id)
            continue
        locks.append(lock)
        frames, checkpoint = run_files(data_dir, name, run.run_id)
        try:
            point = resume_point(checkpoint, frames)
        except (RuntimeError, ValueError) as exc:  # nothing to continue from: the run keeps its data
            store.set_run(run.run_id, status="failed", error=f"cannot resume: {exc}", ended_at=utcnow())
            outcome.finished[run.run_id] = "failed"
            continue
        if point is not None and point.mode == "state":
            trim_run_data(store, run.run_id, point.t_frame_s, point.frames)
        else:
            clear_run_data(store, run.run_id, keep_notes=point is not None)
        start_t = checkpoint_time(checkpoint)
        if start_t is not None:
            outcome.resumed.append(run.run_id)
        store.set_run(run.run_id, status="queued", error=None, ended_at=None, tau_m_s=None,
                      tau_m_censored=False, tau_m_lower_s=None, n_escaped=stored_escapes(store, run.run_id))
        todo.append((run, start_t or 0.0))
    try:
        if todo:
            _execute(store, spec, data_dir, client, todo, outcome, progress, control, on_result)
    finally:
        for fd in locks:
            os.close(fd)  # releases the claim
    outcome.wall_s = time.perf_counter() - t0
    return outcome


def check_run_ids(name: str, planned: list[PlannedRun], only: Collection[int]) -> None:
    """Refuse run ids that are not runs of sweep ``name`` (its ``planned`` runs), naming those that are."""
    unknown = sorted(set(only) - {r.run_id for r in planned})
    if unknown or not only:
        runs = "; ".join(f"{r.run_id}: Γ_f {r.gamma_f:g} r{r.realization} {r.status}" for r in planned)
        what = f"run ids {unknown} are not" if unknown else "no run ids given: name at least one of"
        raise SweepError(f"{what} runs of sweep {name!r}; its runs: {runs}")


def _claim(data_dir, name: str, run_id: int, *, record: bool = True) -> int | None:
    """Lock a run for this process (an flock on ``run-<id>.lock``, released when the process ends, even
    by kill -9); None when another process holds it: two starts of one sweep never run a run twice.
    With ``record`` the lock file then names this process's pid, so that a service that did not start
    the sweep can stop it (:func:`run_holders`); a probe that only tests the lock records nothing."""
    import fcntl

    frames, _ = run_files(data_dir, name, run_id)
    frames.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(frames.with_suffix(".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    os.ftruncate(fd, 0)
    if record:
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def run_holders(data_dir, name: str, run_ids: Collection[int]) -> dict[int, int | None]:
    """{run id: pid} for those of sweep ``name``'s ``run_ids`` that a live process holds now (its
    ``_claim`` lock); the pid is None where the holder did not write it (a process of an older version)."""
    held: dict[int, int | None] = {}
    for run_id in run_ids:
        lock = run_files(data_dir, name, run_id)[0].with_suffix(".lock")
        if not lock.exists():
            continue  # never claimed: no process runs it
        text = lock.read_text().strip()  # read first: a probe that wins empties the file
        fd = _claim(data_dir, name, run_id, record=False)  # taken and let go at once when nobody holds it
        if fd is None:
            held[run_id] = int(text) if text.isdigit() else None
        else:
            os.close(fd)
    return held


def runs_held(store: Store, data_dir, run_ids: Collection[int]) -> set[int]:
    """Those of ``run_ids`` that a live sweep process holds now (its ``_claim`` lock), e.g. a sweep
    started from the command line on the service's database while the service was down."""
    q = select(Event.run_id, Event.detail).where(Event.kind == "sweep", Event.source == "sweep",
                                                 Event.run_id.in_(list(run_ids)))
    with Session(store.engine) as s:
        by_sweep: dict[str, list[int]] = defaultdict(list)
        for run_id, d in s.execute(q):
            if (d or {}).get("sweep"):
                by_sweep[d["sweep"]].append(run_id)
    return {run_id for name, ids in by_sweep.items() for run_id in run_holders(data_dir, name, ids)}


def _execute(store, spec, data_dir, client, todo, outcome, progress, control, on_result) -> None:
    """Run the claimed runs ``todo`` [(PlannedRun, start time)] on ``client``, storing each result."""
    from distributed import as_completed

    name = spec.sweep_name
    control = control or SweepControl()
    control.event_name = f"shakelab-stop-{name}-{os.getpid()}-{int(time.time() * 1e3)}"
    control._client = client
    total = spec.duration_s * len(todo)
    reached = {run.run_id: t for run, t in todo}
    # part → items stored so far, of each run whose data still comes in (dropped when its result does)
    streamed: dict[int, dict[str, int]] = {run.run_id: {} for run, _ in todo}
    escaped = {run_id: stored_escapes(store, run_id) for run_id in streamed}  # kept by a resume from state
    specs = [task_spec(spec, run, data_dir) for run, _ in todo]
    frames_path = {s["run_id"]: s["frames_path"] for s in specs}
    started: set[int] = set()
    lock = threading.Lock()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(total, 3), unit="sim s", desc=name, dynamic_ncols=True,
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")
        bar.update(round(sum(reached.values()), 3))

    def on_progress(event) -> None:
        msg = event[1] if isinstance(event, tuple) else event
        if not isinstance(msg, dict) or msg.get("sweep") != name:
            return
        run_id = msg.get("run_id")
        with lock:
            if run_id not in reached:
                return
            if run_id not in started:
                started.add(run_id)
                store.set_run(run_id, flush_first=False, status="running", started_at=utcnow())
            t_s = msg.get("t_s")
            if msg.get("compiling"):
                store.update_run_batched(run_id, progress={"t_s": None, "t_end_s": None, "rtf": None,
                                                           "eta_s": None, "message": msg.get("message"),
                                                           "compiling": True})
                return
            if t_s is None:
                return
            gain = max(0.0, t_s - reached[run_id])
            reached[run_id] = max(reached[run_id], t_s)
            if bar is not None and gain:
                bar.update(round(gain, 3))
            if msg.get("data"):  # a run still in ``reached`` is still in ``streamed``: both go together
                escaped[run_id] += store_parts(store, run_id, msg["data"], streamed[run_id],
                                               frames_path[run_id])
            store.update_run_batched(run_id, n_escaped=escaped[run_id],
                                     progress={k: msg.get(k) for k in ("t_s", "t_end_s", "rtf", "eta_s")})

    client.subscribe_topic(PROGRESS_TOPIC, on_progress)
    futures = [client.submit(run_point, s, control.event_name, pure=False,
                             key=f"shakelab-{name}-run-{s['run_id']}-{int(time.time() * 1e3)}")
               for s in specs]
    by_key = {f.key: s["run_id"] for f, s in zip(futures, specs, strict=True)}
    pending = as_completed(futures)

    def collect(fut) -> None:
        run_id = by_key[fut.key]
        try:
            result = fut.result()
        except Exception as exc:  # noqa: BLE001 - a task that died is a failed run, the sweep goes on
            result = {"run_id": run_id, "status": "aborted" if control.stopped.is_set() else "failed",
                      "parts": {}, "frames_path": None, "tau_m": None, "progress": None,
                      "error": f"the task failed: {type(exc).__name__}: {exc}"}
        with lock:  # messages of this run that come after its result are not stored
            stored = streamed.pop(run_id, {})
            left = spec.duration_s - reached.pop(run_id, spec.duration_s)
        status = store_result(store, result, stored)
        outcome.finished[run_id] = status
        if bar is not None and status == "completed" and left > 0:  # a run that ended at its melting
            bar.update(round(left, 3))
        if on_result is not None:
            on_result(run_id, status)

    interrupted = False
    try:
        try:
            for fut in pending:
                collect(fut)
                if control.stopped.is_set():
                    break
        except KeyboardInterrupt:
            interrupted = True
            control.stop()
        if control.stopped.is_set():
            # the tasks see the stop within ~0.3 s, checkpoint and return: store what comes back
            deadline = time.monotonic() + STOP_WAIT_S
            for fut in futures:
                if by_key[fut.key] in outcome.finished:
                    continue
                try:
                    fut.result(timeout=max(0.1, deadline - time.monotonic()))
                except Exception:  # noqa: BLE001 - collected (as failed or stopped) just below
                    pass
                if fut.done():
                    collect(fut)
            for fut in futures:
                if not fut.done():
                    fut.cancel()
            stop_unfinished(store, [r for r in by_key.values() if r not in outcome.finished],
                            "the sweep was stopped before this run returned; start it again to resume")
    finally:
        try:
            client.unsubscribe_topic(PROGRESS_TOPIC)
        except Exception:  # noqa: BLE001 - the client is going away anyway
            pass
        if bar is not None:
            bar.close()
        store.flush()
    if interrupted:
        raise KeyboardInterrupt


def stop_unfinished(store: Store, run_ids, reason: str) -> None:
    """Mark runs that were handed out but never came back ``interrupted`` (resumable)."""
    for run_id in run_ids:
        run = store.get_run(run_id)
        if run is not None and run.status in ("queued", "running"):
            store.set_run(run_id, status="interrupted", ended_at=utcnow(), error=reason)


def carry_sweep(store: Store, name: str, data_dir, to) -> dict:
    """Copy what sweep ``name`` needs to continue elsewhere into the new data folder ``to``: the store
    (a consistent copy of the SQLite database, every sweep in it) and the checkpoints of its runs that
    are not done, without frame files (see "Carrying a sweep" above). Refuses while one of its runs
    is running. Returns {"database": path, "checkpoints": [paths], "bytes": total size}."""
    if not sweep_runs(store, name):
        known = sweep_names(store)
        raise SweepError(f"no sweep named {name!r}; known: {', '.join(known) if known else 'none'}")
    return carry_sweeps(store, [name], data_dir, to)


def carry_sweeps(store: Store, names, data_dir, to) -> dict:
    """:func:`carry_sweep` for several sweeps at once (a calibration study's): one copy of the store and
    the checkpoints of every unfinished run of ``names``."""
    import shutil
    import sqlite3

    url = store.engine.url
    if url.get_backend_name() != "sqlite" or url.database in (None, "", ":memory:"):
        raise SweepError(f"the store is {url.render_as_string(hide_password=True)}: carrying copies a "
                         "SQLite file; copy that database with its own tools, and the checkpoints under "
                         f"{Path(data_dir) / 'sweeps'}")
    to = Path(to)
    if to.exists() and any(to.iterdir()):
        raise SweepError(f"{to}: not empty; carry into a new folder")
    pending = [(name, r) for name in names for r, _ in sweep_runs(store, name)
               if r.status not in SKIPPED_STATUSES]
    locks = []
    try:
        for name, run in pending:
            fd = _claim(data_dir, name, run.id)
            if fd is None:
                raise SweepError(f"run {run.id} of {name!r} is running; stop the sweep first (SIGTERM), so "
                                 "that its checkpoint and its stored data agree")
            locks.append(fd)
        store.flush()
        to.mkdir(parents=True, exist_ok=True)
        database = to / "shakelab.db"
        src, dst = sqlite3.connect(url.database), sqlite3.connect(database)
        try:
            src.backup(dst)
        finally:
            src.close()
            dst.close()
        copied = []
        for name in names:
            (to / "sweeps" / name).mkdir(parents=True, exist_ok=True)
        for name, run in pending:
            _, checkpoint = run_files(data_dir, name, run.id)
            if checkpoint.exists():
                copied.append(Path(shutil.copy2(checkpoint, to / "sweeps" / name / checkpoint.name)))
    finally:
        for fd in locks:
            os.close(fd)
    return {"database": database, "checkpoints": copied,
            "bytes": database.stat().st_size + sum(c.stat().st_size for c in copied)}


def checkpoint_time(path: Path) -> float | None:
    """Time (s from the quench) a checkpoint file has reached, or None when there is none usable."""
    if not path.exists():
        return None
    try:
        from twin.frames import load_checkpoint

        meta, arrays = load_checkpoint(path)
        proto = QuenchProtocol.from_dict(meta["protocol"])
        return float(proto.t_start + int(arrays["step"][0]) * float(meta["dt"]))
    except Exception:  # noqa: BLE001 - an unreadable checkpoint is ignored: the run starts over
        log.warning("sweep: checkpoint %s is unreadable; the run starts over", path)
        path.unlink(missing_ok=True)
        return None


def _last_samples(store: Store, run_id: int) -> dict:
    last = {name: store.last_sample(run_id, name) for name in ("phi_s", "n_c")}
    return {name: list(tv) for name, tv in last.items() if tv is not None}


def sweep_summary(store: Store, name: str, *, last_samples: bool = True) -> dict:
    """The sweep's identity and the state of each of its runs (the REST API's sweep object); a run
    not completed carries its newest Φ_s and N_c (``last``: {name: [t_s, value]}), how near it is to
    melting — two reads a run, skipped (``last`` empty) where a caller wants only the counts."""
    runs = sweep_runs(store, name)
    if not runs:
        raise SweepError(f"no sweep named {name!r}")
    counts: dict[str, int] = defaultdict(int)
    items = []
    for run, detail in runs:
        counts[run.status] += 1
        items.append({"run_id": run.id, "gamma_f": run.gamma_f, "realization": detail["realization"],
                      "seed": run.seed, "status": run.status, "tau_m_s": run.tau_m_s,
                      "tau_m_censored": bool(run.tau_m_censored), "tau_m_lower_s": run.tau_m_lower_s,
                      "n_escaped": run.n_escaped or 0, "progress": run.progress, "error": run.error,
                      "last": _last_samples(store, run.id) if last_samples and run.status != "completed"
                      else {}})
    return {"name": name, "spec": runs[0][1]["spec"], "counts": dict(counts), "runs": items}


__all__ = [
    "PlannedRun",
    "SweepControl",
    "SweepError",
    "SweepOutcome",
    "SweepSpec",
    "check_materials",
    "check_run_ids",
    "clear_run_data",
    "close_client",
    "parse_gamma_f",
    "plan_sweep",
    "resolve_materials",
    "run_point",
    "run_sweep",
    "run_holders",
    "runs_held",
    "store_parts",
    "store_result",
    "stored_spec",
    "sweep_client",
    "sweep_names",
    "sweep_runs",
    "sweep_summary",
    "task_spec",
]
