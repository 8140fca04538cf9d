"""The first schema: runs, series chunks, events, g(r) snapshots, frame references, fits.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

TZ = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "runs",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("gamma0", sa.Float, nullable=False),
        sa.Column("gamma_f", sa.Float, nullable=False),
        sa.Column("f0_hz", sa.Float, nullable=False),
        sa.Column("f_hz", sa.Float, nullable=False),
        sa.Column("prep_s", sa.Float, nullable=False),
        sa.Column("duration", sa.Float, nullable=False),
        sa.Column("lattice", sa.Integer, nullable=False),
        sa.Column("model", sa.String(32), nullable=False),
        sa.Column("preset", sa.String(32), nullable=False),
        sa.Column("seed", sa.Integer, nullable=False),
        sa.Column("protocol", sa.JSON, nullable=False),
        sa.Column("instruments", sa.JSON, nullable=True),
        sa.Column("created_at", TZ, nullable=False),
        sa.Column("started_at", TZ, nullable=True),
        sa.Column("ended_at", TZ, nullable=True),
        sa.Column("error", sa.Text, nullable=True),
        sa.Column("linked_run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="SET NULL"),
                  nullable=True),
        sa.Column("progress", sa.JSON, nullable=True),
        sa.Column("tau_m_s", sa.Float, nullable=True),
        sa.Column("tau_m_censored", sa.Boolean, nullable=False),
        sa.Column("tau_m_lower_s", sa.Float, nullable=True),
        sa.Column("n_escaped", sa.Integer, nullable=False),
        sa.Column("frames_path", sa.Text, nullable=True),
    )
    op.create_index("ix_runs_kind", "runs", ["kind"])
    op.create_index("ix_runs_status", "runs", ["status"])
    op.create_index("ix_runs_gamma_f", "runs", ["gamma_f"])

    op.create_table(
        "series_chunks",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("name", sa.String(32), nullable=False),
        sa.Column("n", sa.Integer, nullable=False),
        sa.Column("t_first", sa.Float, nullable=False),
        sa.Column("t_last", sa.Float, nullable=False),
        sa.Column("t", sa.LargeBinary, nullable=False),
        sa.Column("v", sa.LargeBinary, nullable=False),
        sa.Column("sigma", sa.LargeBinary, nullable=True),
    )
    op.create_index("ix_series_chunks_run_name_id", "series_chunks", ["run_id", "name", "id"])

    op.create_table(
        "events",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("t_s", sa.Float, nullable=True),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("detail", sa.JSON, nullable=True),
        sa.Column("source", sa.String(16), nullable=False),
        sa.Column("created_at", TZ, nullable=False),
    )
    op.create_index("ix_events_run_id", "events", ["run_id", "id"])

    op.create_table(
        "rdf_snapshots",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("t_s", sa.Float, nullable=False),
        sa.Column("r", sa.LargeBinary, nullable=False),
        sa.Column("g", sa.LargeBinary, nullable=False),
    )
    op.create_index("ix_rdf_run_id", "rdf_snapshots", ["run_id", "id"])

    op.create_table(
        "frames",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("k", sa.Integer, nullable=False),
        sa.Column("t_s", sa.Float, nullable=False),
        sa.Column("path", sa.Text, nullable=False),
    )
    op.create_index("ix_frames_run_k", "frames", ["run_id", "k"], unique=True)

    op.create_table(
        "fits",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("created_at", TZ, nullable=False),
        sa.Column("selection", sa.JSON, nullable=False),
        sa.Column("result", sa.JSON, nullable=False),
    )


def downgrade() -> None:
    for name in ("fits", "frames", "rdf_snapshots", "events", "series_chunks", "runs"):
        op.drop_table(name)
