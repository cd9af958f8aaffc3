"""Rows nothing needs any more: bearer tokens past their expiry, idempotency keys past their retention.

Run at start-up and then every ``housekeeping_interval_s`` by the application's lifespan. Audit rows
are never purged (they are append-only); each purge that deletes something writes one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import delete

from app.server.audit import audit
from app.server.db import Database
from app.server.models import IdempotencyRow, Token

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Purged:
    tokens: int
    idempotency_keys: int


def purge_expired(database: Database, now: datetime, idempotency_ttl_s: float) -> Purged:
    """Delete tokens that expired before ``now`` and idempotency keys older than ``idempotency_ttl_s``."""
    with database.write_sessions.begin() as session:
        tokens = session.execute(delete(Token).where(Token.expires_at < now)).rowcount
        keys = session.execute(
            delete(IdempotencyRow).where(IdempotencyRow.created_at < now - timedelta(seconds=idempotency_ttl_s))
        ).rowcount
        if tokens or keys:
            audit(session, "housekeeping.purge", actor=None, actor_name="softgrasp", tokens=tokens, idempotency_keys=keys)
    if tokens or keys:
        log.info("purged %d expired tokens and %d idempotency keys", tokens, keys)
    return Purged(tokens=tokens, idempotency_keys=keys)
