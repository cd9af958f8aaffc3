"""Executions: start only with a valid approval whose plan hash the rig's plan (recompiled at the
approved speed scale) still has, an Idempotency-Key, the stop latch clear, the hand initialised
since its power-up and no rig procedure running; one per rig. The same key with the same request
replays the first answer; every refusal is audited."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.server.audit import audit
from app.server.models import ApprovalRow, ExecutionRow, IdempotencyRow, RunRow, TrajectoryRow
from app.server.principals import Principal
from app.server.schemas import ExecutionCreate, ExecutionPublic
from app.server.services import Services
from app.server.services.refusals import Refusal, conflict, invalid, not_found
from app.server.services.trajectories import current_plan
from app.server.states import ExecutionState
from app.server.workers.execution import RigBusy
from hardware.plan import ExecutionPlan

HAND_FIX = 'initialise it first: POST /api/v1/rig/hand/initialize (operator; the fingers move), or "Initialise hand…" in the console'
# What an idempotency record replays: the answer given to the first request (201 Created).
CREATED_STATUS = 201


@dataclass(frozen=True)
class StartAnswer:
    """The execution as created (``ExecutionPublic`` as JSON); ``replayed`` when it is the stored
    answer to an earlier request with the same key, ``status_code`` the one that request got."""

    document: dict[str, Any]
    status_code: int = CREATED_STATUS
    replayed: bool = False


def fingerprint(body: ExecutionCreate) -> str:
    return hashlib.sha256(json.dumps(body.model_dump(), sort_keys=True).encode()).hexdigest()


def replay(record: IdempotencyRow, request_fingerprint: str) -> StartAnswer:
    if record.fingerprint != request_fingerprint:
        raise invalid("Idempotency-Key: this key was used for a different request")
    return StartAnswer(json.loads(record.response), record.status_code, replayed=True)


def check_and_create(
    services: Services, session: Session, user: Principal, body: ExecutionCreate, key: str, request_fingerprint: str
) -> tuple[StartAnswer, int | None, ExecutionPlan | None]:
    """One transaction: replay, refuse (``Refusal``), or create the execution as executing."""
    record = session.scalars(select(IdempotencyRow).where(IdempotencyRow.user_id == user.id, IdempotencyRow.key == key)).first()
    if record is not None:
        return replay(record, request_fingerprint), None, None
    if (latched := services.rig.gate.reason) is not None:
        raise conflict(latched)
    if not services.rig.hand.initialized:
        raise conflict(f"the hand is not initialised since its power-up; {HAND_FIX}")
    approval = session.get(ApprovalRow, body.approval_id)
    if approval is None:
        raise not_found("approval", body.approval_id)
    now = datetime.now(timezone.utc)
    if approval.trajectory_sha256 != body.trajectory_sha256:
        raise conflict(f"trajectory_sha256: approval {approval.id} is for {approval.trajectory_sha256}, not {body.trajectory_sha256}")
    if approval.revoked_at is not None:
        raise conflict(f"approval {approval.id} was revoked")
    if approval.expires_at <= now:
        raise conflict(f"approval {approval.id} expired at {approval.expires_at.isoformat()}")
    used = session.scalar(select(ExecutionRow.id).where(ExecutionRow.approval_id == approval.id))
    if used is not None:
        raise conflict(f"approval {approval.id} was already used by execution {used}; approve again")
    if approval.plan_sha256 is None:
        raise conflict(f"approval {approval.id} predates plan hashes; review the plan and approve again")
    trajectory_row = session.get(TrajectoryRow, approval.trajectory_id)
    if trajectory_row is None:
        raise conflict(f"the trajectory of approval {approval.id} no longer exists")
    if trajectory_row.sha256 != approval.trajectory_sha256:
        raise conflict(f"trajectory {trajectory_row.id} hashes to {trajectory_row.sha256}, not the approved {approval.trajectory_sha256}")
    plan, problem = current_plan(services, session.get(RunRow, trajectory_row.run_id), trajectory_row, approval.speed_scale)
    if plan is None:
        raise conflict(problem)
    if plan.sha256 != approval.plan_sha256:
        raise conflict(
            f"the plan recompiled now at the approved speed scale {approval.speed_scale:g} hashes to "
            f"{plan.sha256}, not the approved {approval.plan_sha256} "
            "(calibration, limits or rig changed); nothing was sent: review it and approve again"
        )
    busy = session.scalar(
        select(ExecutionRow.id).where(ExecutionRow.rig == services.rig.name, ExecutionRow.state == ExecutionState.EXECUTING)
    )
    if busy is not None:
        raise conflict(f"rig '{services.rig.name}' is busy with execution {busy}")
    execution = ExecutionRow(
        approval_id=approval.id,
        trajectory_id=trajectory_row.id,
        trajectory_sha256=approval.trajectory_sha256,
        rig=services.rig.name,
        backend=services.settings.backend,
        state=ExecutionState.EXECUTING,
        segment_count=len(plan.segments),
        plan_sha256=plan.sha256,
        calibration_sha256=plan.calibration_sha256,
        speed_scale=approval.speed_scale,
        started_by=user.id,
    )
    session.add(execution)
    session.flush()
    document = ExecutionPublic.model_validate(execution).model_dump(mode="json")
    session.add(
        IdempotencyRow(
            user_id=user.id,
            key=key,
            fingerprint=request_fingerprint,
            status_code=CREATED_STATUS,
            response=json.dumps(document, allow_nan=False),
        )
    )
    return StartAnswer(document), execution.id, plan


def start(services: Services, session: Session, user: Principal, body: ExecutionCreate, idempotency_key: str, client: str) -> StartAnswer:
    """Check, create and start the execution, or replay the answer to the same key; a refusal is audited, then raised."""
    request_fingerprint = fingerprint(body)
    try:
        if not idempotency_key.strip():
            raise invalid("Idempotency-Key: must not be blank (a fresh random value per intended execution)")
        with services.executions.execution_claim():
            return _create_and_start(services, session, user, body, idempotency_key, request_fingerprint, client)
    except RigBusy as busy:
        refusal = conflict(str(busy))
    except Refusal as caught:
        refusal = caught
    with services.database.write_sessions.begin() as audit_session:
        audit(
            audit_session,
            "execution.start",
            actor=user,
            outcome="refused",
            target_type="approval",
            target_id=body.approval_id,
            client=client,
            sha256=body.trajectory_sha256,
            refusal=refusal.reason,
            reason=refusal.message,
        )
    raise refusal from None


def _create_and_start(
    services: Services,
    session: Session,
    user: Principal,
    body: ExecutionCreate,
    idempotency_key: str,
    request_fingerprint: str,
    client: str,
) -> StartAnswer:
    """Commit the execution (or replay, or raise ``Refusal``), then start it: inside the rig claim."""
    try:
        with session.begin():
            answer, execution_id, plan = check_and_create(services, session, user, body, idempotency_key, request_fingerprint)
            if execution_id is not None and plan is not None:
                audit(
                    session,
                    "execution.start",
                    actor=user,
                    target_type="execution",
                    target_id=execution_id,
                    client=client,
                    approval_id=body.approval_id,
                    sha256=body.trajectory_sha256,
                    rig=services.rig.name,
                    plan_sha256=plan.sha256,
                    calibration_sha256=plan.calibration_sha256,
                    speed_scale=plan.speed_scale,
                )
    except IntegrityError:
        # A concurrent request (PostgreSQL) won the race for this key or for the rig.
        with session.begin():
            record = session.scalars(
                select(IdempotencyRow).where(IdempotencyRow.user_id == user.id, IdempotencyRow.key == idempotency_key)
            ).first()
            if record is None:
                raise conflict(f"rig '{services.rig.name}' is busy or the approval was just used") from None
            return replay(record, request_fingerprint)
    if execution_id is not None and plan is not None:
        services.executions.start(execution_id, plan)
    return answer
