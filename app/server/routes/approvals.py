"""Approvals: an operator approves exactly one device plan (its hash, over what will move, the
trajectory, the calibration, the device limits, the rig and the speed scale chosen before the
review); approvals expire and can be revoked."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, status
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.server.audit import audit
from app.server.deps import (
    Operator,
    ReadSession,
    ServicesDep,
    Viewer,
    WriteSession,
    client_address,
)
from app.server.models import ApprovalRow, ExecutionRow, RunRow, TrajectoryRow, User
from app.server.routes.common import PathId, get_or_404
from app.server.routes.trajectories import current_plan
from app.server.schemas import ApprovalCreate, ApprovalPublic, ErrorPublic

router = APIRouter(prefix="/approvals", tags=["approvals"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})


def is_active(approval: ApprovalRow, used: bool, now: datetime | None = None) -> bool:
    now = now or datetime.now(timezone.utc)
    return approval.revoked_at is None and approval.expires_at > now and not used


def approval_public(session: Session, approval: ApprovalRow) -> ApprovalPublic:
    names = dict(session.execute(select(User.id, User.username).where(User.id.in_([approval.approved_by, approval.revoked_by or -1]))).all())
    execution_id = session.scalar(select(ExecutionRow.id).where(ExecutionRow.approval_id == approval.id))
    return ApprovalPublic(
        id=approval.id, trajectory_id=approval.trajectory_id, trajectory_sha256=approval.trajectory_sha256,
        plan_sha256=approval.plan_sha256, calibration_sha256=approval.calibration_sha256, speed_scale=approval.speed_scale,
        approved_by=names.get(approval.approved_by, "?"), created_at=approval.created_at, expires_at=approval.expires_at,
        revoked_at=approval.revoked_at, revoked_by=names.get(approval.revoked_by) if approval.revoked_by else None,
        used_by_execution=execution_id, active=is_active(approval, execution_id is not None),
    )


def active_approval(session: Session, trajectory_id: int) -> ApprovalRow | None:
    now = datetime.now(timezone.utc)
    candidates = session.scalars(
        select(ApprovalRow).where(ApprovalRow.trajectory_id == trajectory_id, ApprovalRow.revoked_at.is_(None),
                                  ApprovalRow.expires_at > now)
    ).all()
    used = set(session.scalars(select(ExecutionRow.approval_id).where(ExecutionRow.approval_id.in_([c.id for c in candidates]))))
    return next((c for c in candidates if c.id not in used), None)


@router.post("", response_model=ApprovalPublic, status_code=201, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def approve(body: ApprovalCreate, user: Operator, request: Request, services: ServicesDep, session: WriteSession) -> ApprovalPublic:
    client = client_address(request)
    with session.begin():
        trajectory = session.scalars(
            select(TrajectoryRow).where(TrajectoryRow.id == body.trajectory_id).with_for_update()
        ).first()
        reason = None
        if trajectory is None:
            reason = (404, f"trajectory {body.trajectory_id} not found")
        elif trajectory.sha256 != body.trajectory_sha256:
            reason = (409, f"trajectory_sha256: {body.trajectory_sha256} is not the hash of trajectory {trajectory.id} ({trajectory.sha256})")
        elif not trajectory.valid:
            reason = (409, f"trajectory {trajectory.id} fails validation against rig '{trajectory.rig}'; it cannot be approved")
        elif trajectory.rig != services.rig.name:
            reason = (409, f"trajectory {trajectory.id} was validated for rig '{trajectory.rig}', not the configured '{services.rig.name}'")
        elif (current := active_approval(session, trajectory.id)) is not None:
            reason = (409, f"trajectory {trajectory.id} already has active approval {current.id}")
        else:
            plan, problem = current_plan(services, session.get(RunRow, trajectory.run_id), trajectory, body.speed_scale)
            if problem is not None:
                reason = (409, problem)
            elif plan.sha256 != body.plan_sha256:
                reason = (409, f"plan_sha256: the plan of trajectory {trajectory.id} on this rig at speed scale "
                               f"{body.speed_scale:g} is {plan.sha256}, not {body.plan_sha256} (another speed scale, "
                               "or the calibration, limits or rig changed): review it again")
        if reason is not None:
            audit(session, "approval.create", actor=user, outcome="refused", target_type="trajectory",
                  target_id=body.trajectory_id, client=client, sha256=body.trajectory_sha256, reason=reason[1])
        else:
            approval = ApprovalRow(
                trajectory_id=trajectory.id, trajectory_sha256=trajectory.sha256, plan_sha256=plan.sha256,
                calibration_sha256=plan.calibration_sha256, speed_scale=body.speed_scale, approved_by=user.id,
                expires_at=datetime.now(timezone.utc) + timedelta(seconds=services.settings.approval_ttl_s),
            )
            session.add(approval)
            session.flush()
            audit(session, "approval.create", actor=user, target_type="approval", target_id=approval.id, client=client,
                  trajectory_id=trajectory.id, sha256=trajectory.sha256, plan_sha256=plan.sha256,
                  calibration_sha256=plan.calibration_sha256, speed_scale=body.speed_scale,
                  expires_at=approval.expires_at.isoformat())
            result = approval_public(session, approval)
    if reason is not None:
        raise HTTPException(reason[0], reason[1])
    return result


@router.get("", response_model=list[ApprovalPublic])
def list_approvals(
    user: Viewer, session: ReadSession, trajectory_id: Annotated[int | None, Query(ge=1, le=2**53)] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> list[ApprovalPublic]:
    query = select(ApprovalRow).order_by(ApprovalRow.id.desc()).limit(limit)
    if trajectory_id is not None:
        query = query.where(ApprovalRow.trajectory_id == trajectory_id)
    return [approval_public(session, a) for a in session.scalars(query).all()]


@router.get("/{approval_id}", response_model=ApprovalPublic, responses={404: {"model": ErrorPublic}})
def read_approval(approval_id: PathId, user: Viewer, session: ReadSession) -> ApprovalPublic:
    return approval_public(session, get_or_404(session, ApprovalRow, approval_id, "approval"))


@router.post("/{approval_id}/revoke", response_model=ApprovalPublic, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def revoke(approval_id: PathId, user: Operator, request: Request, session: WriteSession) -> ApprovalPublic:
    with session.begin():
        approval = get_or_404(session, ApprovalRow, approval_id, "approval")
        refused = "it is already revoked" if approval.revoked_at is not None else None
        if refused:
            audit(session, "approval.revoke", actor=user, outcome="refused", target_type="approval", target_id=approval_id,
                  client=client_address(request), reason=refused)
        else:
            approval.revoked_at = datetime.now(timezone.utc)
            approval.revoked_by = user.id
            audit(session, "approval.revoke", actor=user, target_type="approval", target_id=approval_id, client=client_address(request))
            session.flush()
            result = approval_public(session, approval)
    if refused:
        raise HTTPException(status.HTTP_409_CONFLICT, f"approval {approval_id}: {refused}")
    return result
