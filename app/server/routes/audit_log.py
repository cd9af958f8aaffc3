"""The audit log: read-only (no endpoint updates or deletes it; triggers refuse it in the database)."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, Query
from sqlalchemy import func, select

from app.server.deps import Operator, ReadSession
from app.server.models import AuditRow
from app.server.schemas import AuditList, AuditPublic, ErrorPublic

router = APIRouter(prefix="/audit", tags=["audit"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})


@router.get("", response_model=AuditList)
def list_audit(
    user: Operator,
    session: ReadSession,
    action: Annotated[str | None, Query(max_length=64)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
) -> AuditList:
    query = select(AuditRow)
    counted = select(func.count()).select_from(AuditRow)
    if action is not None:
        query, counted = query.where(AuditRow.action == action), counted.where(AuditRow.action == action)
    rows = session.scalars(query.order_by(AuditRow.id.desc()).limit(limit).offset(offset)).all()
    data = [
        AuditPublic(
            id=r.id,
            at=r.at,
            actor_name=r.actor_name,
            action=r.action,
            target_type=r.target_type,
            target_id=r.target_id,
            outcome=r.outcome,
            detail=json.loads(r.detail),
            client=r.client,
        )
        for r in rows
    ]
    return AuditList(data=data, count=session.scalar(counted) or 0)
