"""Executions: start only with a valid approval whose plan hash the rig's plan (recompiled at the
approved speed scale) still has, an Idempotency-Key, the stop latch clear, the hand initialised
since its power-up and no rig procedure running; one per rig; live progress; POST /stop
(separate router) latches the rig and aborts everything."""

from __future__ import annotations

import hashlib
import json
from datetime import datetime, timezone
from typing import Annotated

from fastapi import APIRouter, Header, HTTPException, Request
from fastapi.responses import JSONResponse, StreamingResponse
from sqlalchemy import Connection, bindparam, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.server.audit import audit
from app.server.deps import Operator, ServicesDep, Viewer, WriteSession, client_address
from app.server.models import (
    ApprovalRow,
    ExecutionRow,
    IdempotencyRow,
    RunRow,
    TrajectoryRow,
    User,
)
from app.server.routes.common import (
    PathId,
    first_or_404,
    progress_stream,
    public_columns,
)
from app.server.routes.trajectories import current_plan
from app.server.schemas import (
    ErrorPublic,
    ExecutionCreate,
    ExecutionList,
    ExecutionPublic,
)
from app.server.services import Services
from app.server.workers.execution import RigBusy
from hardware.plan import ExecutionPlan

HAND_FIX = ("initialise it first: POST /api/v1/rig/hand/initialize (operator; the fingers move), "
            "or \"Initialise hand…\" in the console")

router = APIRouter(prefix="/executions", tags=["executions"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})

EXECUTION_PAGE = select(*public_columns(ExecutionRow, ExecutionPublic)).order_by(ExecutionRow.id.desc()).limit(100)
EXECUTION_COUNT = select(func.count()).select_from(ExecutionRow)
EXECUTION_STATUS = select(*public_columns(ExecutionRow, ExecutionPublic)).where(ExecutionRow.id == bindparam("id"))

IDEMPOTENCY_KEY_MAX = 255


class Refusal(Exception):
    def __init__(self, status_code: int, message: str) -> None:
        self.status_code = status_code
        self.message = message
        super().__init__(message)


def fingerprint(body: ExecutionCreate) -> str:
    return hashlib.sha256(json.dumps(body.model_dump(), sort_keys=True).encode()).hexdigest()


def replay(record: IdempotencyRow, request_fingerprint: str) -> JSONResponse:
    if record.fingerprint != request_fingerprint:
        raise Refusal(422, "Idempotency-Key: this key was used for a different request")
    return JSONResponse(json.loads(record.response), status_code=record.status_code, headers={"Idempotent-Replayed": "true"})


def check_and_create(session: Session, services: Services, user: User, body: ExecutionCreate, key: str, request_fingerprint: str) -> tuple[JSONResponse, int | None, ExecutionPlan | None]:
    """One transaction: replay, refuse (``Refusal``), or create the execution as ``executing``."""
    record = session.scalars(select(IdempotencyRow).where(IdempotencyRow.user_id == user.id, IdempotencyRow.key == key)).first()
    if record is not None:
        return replay(record, request_fingerprint), None, None
    if (latched := services.rig.gate.reason) is not None:
        raise Refusal(409, latched)
    if not services.rig.hand.initialized:
        raise Refusal(409, f"the hand is not initialised since its power-up; {HAND_FIX}")
    approval = session.get(ApprovalRow, body.approval_id)
    if approval is None:
        raise Refusal(404, f"approval {body.approval_id} not found")
    now = datetime.now(timezone.utc)
    if approval.trajectory_sha256 != body.trajectory_sha256:
        raise Refusal(409, f"trajectory_sha256: approval {approval.id} is for {approval.trajectory_sha256}, not {body.trajectory_sha256}")
    if approval.revoked_at is not None:
        raise Refusal(409, f"approval {approval.id} was revoked")
    if approval.expires_at <= now:
        raise Refusal(409, f"approval {approval.id} expired at {approval.expires_at.isoformat()}")
    used = session.scalar(select(ExecutionRow.id).where(ExecutionRow.approval_id == approval.id))
    if used is not None:
        raise Refusal(409, f"approval {approval.id} was already used by execution {used}; approve again")
    if approval.plan_sha256 is None:
        raise Refusal(409, f"approval {approval.id} predates plan hashes; review the plan and approve again")
    trajectory_row = session.get(TrajectoryRow, approval.trajectory_id)
    if trajectory_row is None:
        raise Refusal(409, f"the trajectory of approval {approval.id} no longer exists")
    if trajectory_row.sha256 != approval.trajectory_sha256:
        raise Refusal(409, f"trajectory {trajectory_row.id} hashes to {trajectory_row.sha256}, not the approved {approval.trajectory_sha256}")
    plan, problem = current_plan(services, session.get(RunRow, trajectory_row.run_id), trajectory_row, approval.speed_scale)
    if plan is None:
        raise Refusal(409, problem)
    if plan.sha256 != approval.plan_sha256:
        raise Refusal(409, f"the plan recompiled now at the approved speed scale {approval.speed_scale:g} hashes to "
                           f"{plan.sha256}, not the approved {approval.plan_sha256} "
                           "(calibration, limits or rig changed); nothing was sent: review it and approve again")
    busy = session.scalar(select(ExecutionRow.id).where(ExecutionRow.rig == services.rig.name, ExecutionRow.state == "executing"))
    if busy is not None:
        raise Refusal(409, f"rig '{services.rig.name}' is busy with execution {busy}")
    execution = ExecutionRow(
        approval_id=approval.id, trajectory_id=trajectory_row.id, trajectory_sha256=approval.trajectory_sha256,
        rig=services.rig.name, backend=services.settings.backend, state="executing",
        segment_count=len(plan.segments), plan_sha256=plan.sha256, calibration_sha256=plan.calibration_sha256,
        speed_scale=approval.speed_scale, started_by=user.id,
    )
    session.add(execution)
    session.flush()
    document = ExecutionPublic.model_validate(execution).model_dump(mode="json")
    session.add(IdempotencyRow(user_id=user.id, key=key, fingerprint=request_fingerprint, status_code=201,
                               response=json.dumps(document, allow_nan=False)))
    return JSONResponse(document, status_code=201), execution.id, plan


@router.post("", response_model=ExecutionPublic, status_code=201, responses={
    400: {"model": ErrorPublic}, 404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}, 422: {"model": ErrorPublic},
})
def start_execution(
    body: ExecutionCreate, user: Operator, request: Request, services: ServicesDep, session: WriteSession,
    idempotency_key: Annotated[str, Header(alias="Idempotency-Key", min_length=1, max_length=IDEMPOTENCY_KEY_MAX,
                                           description="a fresh random value per intended execution; "
                                                       "the same key with the same request replays the response")],
) -> JSONResponse:
    client = client_address(request)
    request_fingerprint = fingerprint(body)
    try:
        if not idempotency_key.strip():
            raise Refusal(422, "Idempotency-Key: must not be blank (a fresh random value per intended execution)")
        with services.executions.execution_claim():
            return create_and_start(session, services, user, body, idempotency_key, request_fingerprint, client)
    except RigBusy as busy:
        refusal = Refusal(409, str(busy))
    except Refusal as caught:
        refusal = caught
    with services.database.write_sessions.begin() as audit_session:
        audit(audit_session, "execution.start", actor=user, outcome="refused", target_type="approval",
              target_id=body.approval_id, client=client, sha256=body.trajectory_sha256, status=refusal.status_code,
              reason=refusal.message)
    raise HTTPException(refusal.status_code, refusal.message) from None


def create_and_start(session: Session, services: Services, user: User, body: ExecutionCreate, idempotency_key: str,
                     request_fingerprint: str, client: str) -> JSONResponse:
    """Commit the execution (or replay, or raise ``Refusal``), then start it: inside the rig claim."""
    try:
        with session.begin():
            response, execution_id, plan = check_and_create(session, services, user, body, idempotency_key, request_fingerprint)
            if execution_id is not None:
                audit(session, "execution.start", actor=user, target_type="execution", target_id=execution_id, client=client,
                      approval_id=body.approval_id, sha256=body.trajectory_sha256, rig=services.rig.name,
                      plan_sha256=plan.sha256, calibration_sha256=plan.calibration_sha256, speed_scale=plan.speed_scale)
    except IntegrityError:
        # A concurrent request (PostgreSQL) won the race for this key or for the rig.
        with session.begin():
            record = session.scalars(select(IdempotencyRow).where(
                IdempotencyRow.user_id == user.id, IdempotencyRow.key == idempotency_key)).first()
            if record is None:
                raise Refusal(409, f"rig '{services.rig.name}' is busy or the approval was just used") from None
            return replay(record, request_fingerprint)
    if execution_id is not None and plan is not None:
        services.executions.start(execution_id, plan)
    return response


@router.get("", response_model=ExecutionList)
async def list_executions(user: Viewer, services: ServicesDep) -> ExecutionList:
    return await services.database.read(execution_page)


def execution_page(connection: Connection) -> ExecutionList:
    rows = connection.execute(EXECUTION_PAGE)
    return ExecutionList(data=[ExecutionPublic.model_validate(r) for r in rows], count=connection.scalar(EXECUTION_COUNT) or 0)


@router.get("/{execution_id}", response_model=ExecutionPublic, responses={404: {"model": ErrorPublic}})
async def read_execution(execution_id: PathId, user: Viewer, services: ServicesDep) -> ExecutionPublic:
    return await services.database.read(execution_status, execution_id)


def execution_status(connection: Connection, execution_id: int) -> ExecutionPublic:
    return ExecutionPublic.model_validate(first_or_404(connection, EXECUTION_STATUS, execution_id, "execution"))


@router.get("/{execution_id}/events", response_class=StreamingResponse, responses={
    200: {"content": {"text/event-stream": {}}, "description": "progress events until the execution ends"},
    404: {"model": ErrorPublic},
})
async def execution_events(execution_id: PathId, user: Viewer, services: ServicesDep) -> StreamingResponse:
    stored = (await services.database.read(execution_status, execution_id)).model_dump(mode="json")
    return progress_stream(services.board, "execution", execution_id, stored, services.settings.sse_max_duration_s)
