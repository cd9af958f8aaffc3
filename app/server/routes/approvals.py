"""Approvals: an operator approves exactly one device plan, bound to its hash (the rules are
``app.server.services.approvals``); approvals expire and can be revoked."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request

from app.server.deps import Operator, ReadSession, ServicesDep, Viewer, WriteSession, client_address
from app.server.routes.common import PathId
from app.server.schemas import ApprovalCreate, ApprovalPublic, ErrorPublic
from app.server.services import approvals

router = APIRouter(prefix="/approvals", tags=["approvals"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})


@router.post("", response_model=ApprovalPublic, status_code=201, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def approve(body: ApprovalCreate, user: Operator, request: Request, services: ServicesDep, session: WriteSession) -> ApprovalPublic:
    return approvals.approve(services, session, body, user, client_address(request))


@router.get("", response_model=list[ApprovalPublic])
def list_approvals(
    user: Viewer,
    session: ReadSession,
    trajectory_id: Annotated[int | None, Query(ge=1, le=2**53)] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> list[ApprovalPublic]:
    return approvals.approvals(session, trajectory_id, limit)


@router.get("/{approval_id}", response_model=ApprovalPublic, responses={404: {"model": ErrorPublic}})
def read_approval(approval_id: PathId, user: Viewer, session: ReadSession) -> ApprovalPublic:
    return approvals.read(session, approval_id)


@router.post("/{approval_id}/revoke", response_model=ApprovalPublic, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def revoke(approval_id: PathId, user: Operator, request: Request, session: WriteSession) -> ApprovalPublic:
    return approvals.revoke(session, approval_id, user, client_address(request))
