"""The attempts table (SPEC §13): one row per training attempt.

Revision ID: 0001
Revises:
Create Date: 2026-12-18
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "attempts",
        sa.Column("id", sa.Integer(), primary_key=True, autoincrement=True),
        sa.Column("uid", sa.String(32), nullable=False),
        sa.Column("task", sa.String(40), nullable=False),
        sa.Column("kind", sa.String(20), nullable=False),
        sa.Column("model", sa.String(20), nullable=False),
        sa.Column("operator", sa.String(60), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("state", sa.String(10), nullable=False),
        sa.Column("completed", sa.Boolean(), nullable=False),
        sa.Column("total", sa.Float(), nullable=False),
        sa.Column("time_s", sa.Float(), nullable=False),
        sa.Column("result", sa.JSON(), nullable=False),
        sa.Column("recording", sa.String(40), nullable=True),
        sa.UniqueConstraint("uid", name="uq_attempts_uid"),
    )
    op.create_index("ix_attempts_task", "attempts", ["task"])
    op.create_index("ix_attempts_operator", "attempts", ["operator"])


def downgrade() -> None:
    op.drop_index("ix_attempts_operator", table_name="attempts")
    op.drop_index("ix_attempts_task", table_name="attempts")
    op.drop_table("attempts")
