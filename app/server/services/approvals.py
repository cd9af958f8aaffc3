"""Approvals: an operator approves exactly one device plan (its hash, over what will move, the
trajectory, the calibration, the device limits, the rig and the speed scale chosen before the
review); approvals expire, can be revoked, and are used by at most one execution. Every refusal
is audited."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.server.audit import audit
from app.server.models import ApprovalRow, ExecutionRow, RunRow, TrajectoryRow, User
from app.server.principals import Principal
from app.server.schemas import ApprovalCreate, ApprovalPublic
from app.server.services import Services
from app.server.services.refusals import Refusal, conflict, found, not_found
from app.server.services.trajectories import current_plan


def is_active(approval: ApprovalRow, used: bool, now: datetime | None = None) -> bool:
    now = now or datetime.now(timezone.utc)
    return approval.revoked_at is None and approval.expires_at > now and not used


def approval_public(session: Session, approval: ApprovalRow) -> ApprovalPublic:
    names = dict(
        session.execute(select(User.id, User.username).where(User.id.in_([approval.approved_by, approval.revoked_by or -1]))).all()
    )
    execution_id = session.scalar(select(ExecutionRow.id).where(ExecutionRow.approval_id == approval.id))
    return ApprovalPublic(
        id=approval.id,
        trajectory_id=approval.trajectory_id,
        trajectory_sha256=approval.trajectory_sha256,
        plan_sha256=approval.plan_sha256,
        calibration_sha256=approval.calibration_sha256,
        speed_scale=approval.speed_scale,
        approved_by=names.get(approval.approved_by, "?"),
        created_at=approval.created_at,
        expires_at=approval.expires_at,
        revoked_at=approval.revoked_at,
        revoked_by=names.get(approval.revoked_by) if approval.revoked_by else None,
        used_by_execution=execution_id,
        active=is_active(approval, execution_id is not None),
    )


def active_approval(session: Session, trajectory_id: int) -> ApprovalRow | None:
    now = datetime.now(timezone.utc)
    candidates = session.scalars(
        select(ApprovalRow).where(
            ApprovalRow.trajectory_id == trajectory_id, ApprovalRow.revoked_at.is_(None), ApprovalRow.expires_at > now
        )
    ).all()
    used = set(session.scalars(select(ExecutionRow.approval_id).where(ExecutionRow.approval_id.in_([c.id for c in candidates]))))
    return next((c for c in candidates if c.id not in used), None)


def _check_approvable(services: Services, session: Session, body: ApprovalCreate) -> tuple[TrajectoryRow, str, str]:
    """The trajectory (locked) and the plan's and calibration's hashes, or the refusal."""
    trajectory = session.scalars(select(TrajectoryRow).where(TrajectoryRow.id == body.trajectory_id).with_for_update()).first()
    if trajectory is None:
        raise not_found("trajectory", body.trajectory_id)
    if trajectory.sha256 != body.trajectory_sha256:
        raise conflict(f"trajectory_sha256: {body.trajectory_sha256} is not the hash of trajectory {trajectory.id} ({trajectory.sha256})")
    if not trajectory.valid:
        raise conflict(f"trajectory {trajectory.id} fails validation against rig '{trajectory.rig}'; it cannot be approved")
    if trajectory.rig != services.rig.name:
        raise conflict(f"trajectory {trajectory.id} was validated for rig '{trajectory.rig}', not the configured '{services.rig.name}'")
    if (current := active_approval(session, trajectory.id)) is not None:
        raise conflict(f"trajectory {trajectory.id} already has active approval {current.id}")
    plan, problem = current_plan(services, session.get(RunRow, trajectory.run_id), trajectory, body.speed_scale)
    if plan is None:
        raise conflict(problem)
    if plan.sha256 != body.plan_sha256:
        raise conflict(
            f"plan_sha256: the plan of trajectory {trajectory.id} on this rig at speed scale "
            f"{body.speed_scale:g} is {plan.sha256}, not {body.plan_sha256} (another speed scale, "
            "or the calibration, limits or rig changed): review it again"
        )
    return trajectory, plan.sha256, plan.calibration_sha256


def approve(services: Services, session: Session, body: ApprovalCreate, user: Principal, client: str) -> ApprovalPublic:
    """Approve the plan the operator reviewed, bound to its hash; refused (and audited) unless it is still that plan."""
    with session.begin():
        try:
            trajectory, plan_sha256, calibration_sha256 = _check_approvable(services, session, body)
        except Refusal as refusal:
            audit(
                session,
                "approval.create",
                actor=user,
                outcome="refused",
                target_type="trajectory",
                target_id=body.trajectory_id,
                client=client,
                sha256=body.trajectory_sha256,
                reason=refusal.message,
            )
            refused = refusal
        else:
            refused = None
            approval = ApprovalRow(
                trajectory_id=trajectory.id,
                trajectory_sha256=trajectory.sha256,
                plan_sha256=plan_sha256,
                calibration_sha256=calibration_sha256,
                speed_scale=body.speed_scale,
                approved_by=user.id,
                expires_at=datetime.now(timezone.utc) + timedelta(seconds=services.settings.approval_ttl_s),
            )
            session.add(approval)
            session.flush()
            audit(
                session,
                "approval.create",
                actor=user,
                target_type="approval",
                target_id=approval.id,
                client=client,
                trajectory_id=trajectory.id,
                sha256=trajectory.sha256,
                plan_sha256=plan_sha256,
                calibration_sha256=calibration_sha256,
                speed_scale=body.speed_scale,
                expires_at=approval.expires_at.isoformat(),
            )
            result = approval_public(session, approval)
    if refused is not None:
        raise refused
    return result


def approvals(session: Session, trajectory_id: int | None, limit: int) -> list[ApprovalPublic]:
    """The newest ``limit`` approvals, of one trajectory if ``trajectory_id`` is given."""
    query = select(ApprovalRow).order_by(ApprovalRow.id.desc()).limit(limit)
    if trajectory_id is not None:
        query = query.where(ApprovalRow.trajectory_id == trajectory_id)
    return [approval_public(session, a) for a in session.scalars(query).all()]


def read(session: Session, approval_id: int) -> ApprovalPublic:
    return approval_public(session, found(session, ApprovalRow, approval_id, "approval"))


def revoke(session: Session, approval_id: int, user: Principal, client: str) -> ApprovalPublic:
    """Revoke an approval; refused (and audited) if it already is."""
    with session.begin():
        approval = found(session, ApprovalRow, approval_id, "approval")
        refused = "it is already revoked" if approval.revoked_at is not None else None
        if refused:
            audit(
                session,
                "approval.revoke",
                actor=user,
                outcome="refused",
                target_type="approval",
                target_id=approval_id,
                client=client,
                reason=refused,
            )
        else:
            approval.revoked_at = datetime.now(timezone.utc)
            approval.revoked_by = user.id
            audit(session, "approval.revoke", actor=user, target_type="approval", target_id=approval_id, client=client)
            session.flush()
            result = approval_public(session, approval)
    if refused:
        raise conflict(f"approval {approval_id}: {refused}")
    return result
