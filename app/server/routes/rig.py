"""The rig: its state (GET /rig) and its procedures, each run under the execution manager so that
STOP aborts it like an execution, each operator-confirmed and audited.

- POST /rig/hand/initialize: the hand's HI (once per power-up; the fingers move), then the finger
  to its home counts; executions are refused until it has run.
- GET /rig/retract: the retract plan from where the devices are now (read, read-only), with its
  hash; POST /rig/retract with that hash re-reads, recompiles and runs it only if the hash is
  still the same (after an aborted or failed execution: release the finger, return home).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.responses import StreamingResponse

from app.server.audit import audit
from app.server.deps import Operator, ServicesDep, Viewer, client_address
from app.server.principals import Principal
from app.server.rig import Rig, reading_public
from app.server.routes.common import PathId, progress_stream
from app.server.routes.trajectories import SpeedScaleQuery
from app.server.schemas import (
    ErrorPublic,
    HandInitializeRequest,
    HandStatePublic,
    ProcedurePublic,
    RetractPublic,
    RetractRequest,
    RigPublic,
)
from app.server.services import Services
from app.server.workers.execution import Procedure, ProcedureKind, RigBusy
from hardware.dryrun import RigReading
from hardware.errors import HardwareError, TrajectoryValidationError
from hardware.executor import Executor
from hardware.plan import RetractPlan

log = logging.getLogger(__name__)

router = APIRouter(prefix="/rig", tags=["rig"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})


def hand_public(rig: Rig) -> HandStatePublic:
    record = rig.hand.record
    return HandStatePublic(initialized=record.initialized, initialized_at=record.initialized_at,
                           initialized_by=record.initialized_by, cleared_at=record.cleared_at,
                           cleared_reason=record.cleared_reason, durable=rig.hand.path is not None)


def procedure_public(procedure: Procedure) -> ProcedurePublic:
    return ProcedurePublic(id=procedure.id, kind=procedure.kind, state=procedure.state, detail=procedure.detail,
                           plan_sha256=procedure.plan_sha256, started_by=procedure.started_by,
                           started_at=procedure.started_at, finished_at=procedure.finished_at)


@router.get("", response_model=RigPublic)
async def read_rig_state(user: Viewer, services: ServicesDep) -> RigPublic:
    rig = services.rig
    last = services.executions.last_procedure
    return RigPublic(name=rig.name, backend=services.settings.backend, purpose=rig.purpose, identity=rig.identity,
                     hand=hand_public(rig), stop_engaged=rig.gate.reason is not None,
                     busy=services.executions.busy_reason(), last_procedure=procedure_public(last) if last else None)


def refused(services: Services, user: Principal, request: Request, action: str, code: int, message: str) -> HTTPException:
    with services.database.write_sessions.begin() as session:
        audit(session, action, actor=user, outcome="refused", client=client_address(request), status=code, reason=message)
    return HTTPException(code, message)


def start(services: Services, user: Principal, request: Request, action: str, kind: ProcedureKind,
          work: Callable[[Executor], str], plan_sha256: str | None = None, **detail: object) -> ProcedurePublic:
    """Start the procedure (409 while the rig is held or latched), audit who started it."""
    try:
        procedure = services.executions.start_procedure(kind, user.username, work, plan_sha256)
    except RigBusy as busy:
        raise refused(services, user, request, action, status.HTTP_409_CONFLICT, str(busy)) from None
    with services.database.write_sessions.begin() as session:
        audit(session, action, actor=user, target_type="procedure", target_id=procedure.id, client=client_address(request),
              plan_sha256=plan_sha256, **detail)
    return procedure_public(procedure)


@router.post("/hand/initialize", response_model=ProcedurePublic, status_code=202,
             responses={409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}})
def initialize_hand(body: HandInitializeRequest, user: Operator, request: Request, services: ServicesDep) -> ProcedurePublic:
    """The hand's initialisation: HSG first (the strain stop), HI (the finger runs to its stops),
    then the finger to its home counts. Once per power-up; the record is cleared first, so a
    failed or stopped initialisation leaves the hand "not initialised"."""
    rig = services.rig

    def work(executor: Executor) -> str:
        if rig.hand.initialized:
            rig.hand.clear(f"re-initialisation by {user.username}")
        counts = executor.initialize_hand()
        rig.hand.mark_initialized(user.username)
        return f"hand initialised (HI, HSG {rig.calibration.limits.hsg}) by {user.username}; the finger is at {counts} counts"

    return start(services, user, request, "rig.hand.initialize", "hand.initialize", work,
                 was_initialized=rig.hand.initialized)


def read_retract(services: Services, speed_scale: float) -> tuple[RigReading, RetractPlan]:
    """Read the devices (read-only) and compile the retract from where they are; 409 if either fails."""
    rig = services.rig
    try:
        with services.executions.reading("reading the rig for a retract") as recorder:
            reading = rig.read(recorder)
    except RigBusy as busy:
        raise HTTPException(status.HTTP_409_CONFLICT, f"no retract now: {busy}") from None
    except (HardwareError, OSError) as error:
        raise HTTPException(status.HTTP_409_CONFLICT, f"the rig could not be read: {type(error).__name__}: {error}") from None
    try:
        return reading, rig.retract_plan(reading, speed_scale)
    except TrajectoryValidationError as error:
        raise HTTPException(status.HTTP_409_CONFLICT, f"no safe retract from {reading_public(reading).pose_mm} mm: {error}; "
                                                      "bring the arm home with the teach pendant") from None


@router.get("/retract", response_model=RetractPublic, responses={409: {"model": ErrorPublic}})
def review_retract(user: Operator, services: ServicesDep, speed_scale: SpeedScaleQuery = 1.0) -> RetractPublic:
    """What a retract would move now: the finger released to its home counts, the arm home from
    where it stopped; POST its ``sha256`` to run it."""
    reading, plan = read_retract(services, speed_scale)
    return services.rig.retract_public(plan, reading)


@router.post("/retract", response_model=ProcedurePublic, status_code=202,
             responses={409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}})
def run_retract(body: RetractRequest, user: Operator, request: Request, services: ServicesDep) -> ProcedurePublic:
    """Re-read the devices, recompile the retract and run it only if its hash is the one reviewed."""
    action = "rig.retract"
    try:
        reading, plan = read_retract(services, body.speed_scale)
    except HTTPException as error:
        raise refused(services, user, request, action, error.status_code, str(error.detail)) from None
    rig = services.rig
    problem = None
    if plan.sha256 != body.plan_sha256:
        problem = (f"plan_sha256: the retract from where the devices are now hashes to {plan.sha256}, not the reviewed "
                   f"{body.plan_sha256} (they moved since): review it again")
    elif not plan.steps:
        problem = "nothing to retract: the arm is home and the finger at its home counts"
    elif any(step.barrett for step in plan.steps) and not rig.hand.initialized:
        problem = "the hand is not initialised since its power-up; initialise it first (POST /api/v1/rig/hand/initialize)"
    if problem is not None:
        raise refused(services, user, request, action, status.HTTP_409_CONFLICT, problem)

    def work(executor: Executor) -> str:
        report = executor.run(plan)
        x, y, z = report.final_pose.as_tuple()[:3]
        return f"retracted: the arm at ({x:.1f}, {y:.1f}, {z:.1f}) mm, the finger at {report.final_counts} counts"

    return start(services, user, request, action, "retract", work, plan.sha256, speed_scale=body.speed_scale,
                 from_mm=reading_public(reading).pose_mm, from_counts=reading.finger_counts)


@router.get("/procedures/{procedure_id}", response_model=ProcedurePublic, responses={404: {"model": ErrorPublic}})
async def read_procedure(procedure_id: PathId, user: Viewer, services: ServicesDep) -> ProcedurePublic:
    procedure = services.executions.procedure(procedure_id)
    if procedure is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"procedure {procedure_id} not found (only recent ones are kept)")
    return procedure_public(procedure)


@router.get("/procedures/{procedure_id}/events", response_class=StreamingResponse, responses={
    200: {"content": {"text/event-stream": {}}, "description": "progress events until the procedure ends"},
    404: {"model": ErrorPublic},
})
async def procedure_events(procedure_id: PathId, user: Viewer, services: ServicesDep) -> StreamingResponse:
    procedure = services.executions.procedure(procedure_id)
    if procedure is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"procedure {procedure_id} not found (only recent ones are kept)")
    stored = procedure_public(procedure).model_dump(mode="json")
    return progress_stream(services.board, "procedure", procedure_id, stored, services.settings.sse_max_duration_s)
