"""Named material sets: a calibration's best setting saved by name, for runs and sweeps.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "material_sets",
        sa.Column("name", sa.String(64), primary_key=True),
        sa.Column("materials", sa.JSON, nullable=False),
        sa.Column("origin", sa.JSON, nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("material_sets")
