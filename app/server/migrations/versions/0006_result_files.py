"""results in files: a run's result summary and store are files of the data directory, named in its row

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-24

A run solved from this revision on keeps no result document in its row: ``result_path`` names its
summary, relative to the data directory (``results/run-<id>.json``, the store beside it), and
``result_sha256`` is the summary's SHA-256 (the summary carries its store's). Rows solved before keep
their version-1 document in ``result`` and are served from it as they were. A downgrade drops the two
columns: runs solved since then keep their files, but the older code finds no result for them.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


COLUMNS = (("result_path", 255), ("result_sha256", 64))


def upgrade() -> None:
    # Plain ADD/DROP COLUMN, as in 0004 and 0005.
    for column, length in COLUMNS:
        op.add_column("runs", sa.Column(column, sa.String(length=length), nullable=True))


def downgrade() -> None:
    for column, _ in reversed(COLUMNS):
        op.drop_column("runs", column)
