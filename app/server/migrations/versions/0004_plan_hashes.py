"""plan and calibration hashes on approvals and executions; the execution's last completed phase

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-16

Approvals made before this revision carry no plan hash; an execution refuses them (approve again).
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


COLUMNS = (
    ("approvals", "plan_sha256", 64),
    ("approvals", "calibration_sha256", 64),
    ("executions", "plan_sha256", 64),
    ("executions", "calibration_sha256", 64),
    ("executions", "phase", 16),
)


def upgrade() -> None:
    # Plain ADD/DROP COLUMN (SQLite >= 3.35 has both): a batch rebuild of ``executions`` would
    # have to recreate its partial unique index by hand.
    for table, column, length in COLUMNS:
        op.add_column(table, sa.Column(column, sa.String(length=length), nullable=True))


def downgrade() -> None:
    for table, column, _ in reversed(COLUMNS):
        op.drop_column(table, column)
