"""speed scale of approvals and executions

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16

The approval covers the speed scale chosen before it (the plan hash does too); rows made before
this revision were approved at full speed (1.0).
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


TABLES = ("approvals", "executions")


def upgrade() -> None:
    # Plain ADD/DROP COLUMN, as in 0004: a batch rebuild of ``executions`` would have to recreate
    # its partial unique index by hand.
    for table in TABLES:
        op.add_column(table, sa.Column("speed_scale", sa.Float(), nullable=False, server_default=sa.text("1.0")))


def downgrade() -> None:
    for table in reversed(TABLES):
        op.drop_column(table, "speed_scale")
