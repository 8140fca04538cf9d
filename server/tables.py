"""The run store's tables (SQLAlchemy 2 ORM). The schema is created and upgraded by Alembic
(``server/migrations``); change a table here only together with a new migration revision.

Time series are stored in chunks: one row per series per writer batch, holding the batch's samples as
packed little-endian float64 arrays. A million samples are then a few thousand rows, which insert and
read back fast on SQLite and on any other SQLAlchemy database. A chunk's primary key is the series
cursor that ``GET /api/runs/{id}/series/{name}?since=`` takes: ids only grow, so "newer than the
cursor" is "id greater than the cursor".

Units: times in s from the quench (negative during preparation), r in m, Γ dimensionless.
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

RUN_KINDS = ("bench", "twin", "paired")
RUN_STATUSES = ("queued", "running", "completed", "failed", "aborted", "interrupted")
ACTIVE_STATUSES = ("queued", "running")
FINAL_STATUSES = ("completed", "failed", "aborted", "interrupted")


class Base(DeclarativeBase):
    pass


class Run(Base):
    """One quench: on the bench, in the twin, or (kind ``paired``) the bench half of a pair whose
    ``linked_run_id`` is the twin half (and the twin's ``linked_run_id`` points back)."""

    __tablename__ = "runs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    kind: Mapped[str] = mapped_column(String(16), index=True)
    role: Mapped[str] = mapped_column(String(16))  # "bench" or "twin": which half of a pair
    status: Mapped[str] = mapped_column(String(16), index=True)
    gamma0: Mapped[float] = mapped_column(Float)
    gamma_f: Mapped[float] = mapped_column(Float, index=True)
    f0_hz: Mapped[float] = mapped_column(Float)
    f_hz: Mapped[float] = mapped_column(Float)
    prep_s: Mapped[float] = mapped_column(Float)
    duration: Mapped[float] = mapped_column(Float)
    lattice: Mapped[int] = mapped_column(Integer)
    model: Mapped[str] = mapped_column(String(32))
    preset: Mapped[str] = mapped_column(String(32))
    seed: Mapped[int] = mapped_column(Integer)
    protocol: Mapped[dict] = mapped_column(JSON)
    instruments: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    linked_run_id: Mapped[int | None] = mapped_column(
        Integer, ForeignKey("runs.id", ondelete="SET NULL"), nullable=True)
    progress: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    tau_m_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    tau_m_censored: Mapped[bool] = mapped_column(Boolean, default=False)
    tau_m_lower_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    n_escaped: Mapped[int] = mapped_column(Integer, default=0)
    frames_path: Mapped[str | None] = mapped_column(Text, nullable=True)
    # when the store last committed data of the run (samples, events, g(r), frames): where a run a crash
    # left active ended
    last_data_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    # the twin.scene.Materials overrides the run's twin ran with (a twin or paired run's, a sweep's);
    # null (read as {}) for the defaults, a bench run and runs stored before the column
    materials: Mapped[dict | None] = mapped_column(JSON, nullable=True)


class SeriesChunk(Base):
    """A batch of samples of one series of one run; ``t``, ``v`` (and ``sigma``) are packed float64."""

    __tablename__ = "series_chunks"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[int] = mapped_column(Integer, ForeignKey("runs.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(32))
    n: Mapped[int] = mapped_column(Integer)
    t_first: Mapped[float] = mapped_column(Float)
    t_last: Mapped[float] = mapped_column(Float)
    t: Mapped[bytes] = mapped_column(LargeBinary)
    v: Mapped[bytes] = mapped_column(LargeBinary)
    sigma: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)

    __table_args__ = (Index("ix_series_chunks_run_name_id", "run_id", "name", "id"),)


class Event(Base):
    """Something that happened at a time of a run: relay switched, cube escaped, melted, a note."""

    __tablename__ = "events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[int] = mapped_column(Integer, ForeignKey("runs.id", ondelete="CASCADE"))
    t_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    kind: Mapped[str] = mapped_column(String(32))
    detail: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    source: Mapped[str] = mapped_column(String(16), default="run")
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))

    __table_args__ = (Index("ix_events_run_id", "run_id", "id"),)


class RdfSnapshot(Base):
    """g(r; t) of a run at one time: ``r`` (m) and ``g`` packed float64."""

    __tablename__ = "rdf_snapshots"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[int] = mapped_column(Integer, ForeignKey("runs.id", ondelete="CASCADE"))
    t_s: Mapped[float] = mapped_column(Float)
    r: Mapped[bytes] = mapped_column(LargeBinary)
    g: Mapped[bytes] = mapped_column(LargeBinary)

    __table_args__ = (Index("ix_rdf_run_id", "run_id", "id"),)


class FrameRef(Base):
    """Where frame ``k`` of a twin run lies: the run's frame file and the frame's time."""

    __tablename__ = "frames"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[int] = mapped_column(Integer, ForeignKey("runs.id", ondelete="CASCADE"))
    k: Mapped[int] = mapped_column(Integer)
    t_s: Mapped[float] = mapped_column(Float)
    path: Mapped[str] = mapped_column(Text)

    __table_args__ = (Index("ix_frames_run_k", "run_id", "k", unique=True),)


class Fit(Base):
    """A melting-time fit as it was served: the selection it was computed over and its result."""

    __tablename__ = "fits"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    selection: Mapped[dict] = mapped_column(JSON)
    result: Mapped[dict] = mapped_column(JSON)


class MaterialSet(Base):
    """A named set of twin.scene.Materials overrides (a calibration's best trial, saved by name), which
    runs and sweeps take by its name; ``origin`` says where it came from (study, trial, loss)."""

    __tablename__ = "material_sets"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    materials: Mapped[dict] = mapped_column(JSON)
    origin: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
