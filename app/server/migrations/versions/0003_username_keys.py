"""username keys: usernames unique after Unicode NFKC case folding

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16

Adds ``users.username_key`` (NFKC, case folded, NFKC again) with a unique index and fills it for
every existing user, oldest first. A user whose key an older user already holds (``ADMIN`` next to
``admin``, possible before this revision) keeps its row but gets no key, is disabled and has its
tokens revoked: no login can reach it, and an operator decides what to do with it (the warning
names it). Downgrade drops the column and the index; those accounts stay disabled.
"""

from __future__ import annotations

import logging
import unicodedata
from datetime import datetime, timezone

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

log = logging.getLogger("app.server.migrations")

users = sa.table(
    "users",
    sa.column("id", sa.Integer),
    sa.column("username", sa.String),
    sa.column("username_key", sa.String),
    sa.column("disabled", sa.Boolean),
)
tokens = sa.table("tokens", sa.column("user_id", sa.Integer), sa.column("revoked_at", sa.DateTime(timezone=True)))


def username_key(username: str) -> str:
    """As ``app.server.models.username_key`` at this revision (a migration must not follow later edits)."""
    return unicodedata.normalize("NFKC", unicodedata.normalize("NFKC", username).casefold())


def shut_out(connection: sa.Connection, user_id: int, username: str, holder: str) -> None:
    log.warning(
        "user %r (id %d) collides with the older user %r after case folding: disabled, tokens revoked, no login reaches it",
        username,
        user_id,
        holder,
    )
    connection.execute(users.update().where(users.c.id == user_id).values(disabled=True))
    connection.execute(
        tokens.update().where(tokens.c.user_id == user_id, tokens.c.revoked_at.is_(None)).values(revoked_at=datetime.now(timezone.utc))
    )


def fill_keys(connection: sa.Connection) -> None:
    holders: dict[str, str] = {}
    for user_id, username in connection.execute(sa.select(users.c.id, users.c.username).order_by(users.c.id)):
        key = username_key(username)
        if key in holders:
            shut_out(connection, user_id, username, holders[key])
            continue
        holders[key] = username
        connection.execute(users.update().where(users.c.id == user_id).values(username_key=key))


def upgrade() -> None:
    op.add_column("users", sa.Column("username_key", sa.String(length=255), nullable=True))
    fill_keys(op.get_bind())
    op.create_index("uq_users_username_key", "users", ["username_key"], unique=True)


def downgrade() -> None:
    op.drop_index("uq_users_username_key", table_name="users")
    op.drop_column("users", "username_key")
