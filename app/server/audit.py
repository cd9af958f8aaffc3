"""Append-only audit rows, always added to the caller's session (the change's own transaction)."""

from __future__ import annotations

import json
from typing import Any, Literal

from sqlalchemy.orm import Session

from app.server.models import AuditRow, User
from app.server.principals import Principal

Outcome = Literal["ok", "refused", "failed"]


def audit(
    session: Session,
    action: str,
    *,
    actor: User | Principal | None,
    outcome: Outcome = "ok",
    target_type: str | None = None,
    target_id: int | None = None,
    client: str | None = None,
    actor_name: str | None = None,
    **detail: Any,
) -> AuditRow:
    row = AuditRow(
        actor_id=actor.id if actor is not None else None,
        actor_name=actor.username if actor is not None else actor_name,
        action=action,
        target_type=target_type,
        target_id=target_id,
        outcome=outcome,
        detail=json.dumps(detail, sort_keys=True, default=str, allow_nan=False),
        client=client,
    )
    session.add(row)
    return row
