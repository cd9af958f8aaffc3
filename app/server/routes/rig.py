"""The rig: its state (GET /rig) and its procedures, each operator-confirmed and audited (the rules
are ``app.server.services.rig``).

- POST /rig/hand/initialize: the hand's HI (once per power-up; the fingers move), then the finger
  to its home counts; executions are refused until it has run.
- GET /rig/retract: the retract plan from where the devices are now (read, read-only), with its
  hash; POST /rig/retract with that hash re-reads, recompiles and runs it only if the hash is
  still the same (after an aborted or failed execution: release the finger, return home).
"""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from app.server.deps import Operator, ServicesDep, Viewer, client_address
from app.server.routes.common import PathId, SpeedScaleQuery, progress_stream
from app.server.schemas import (
    ErrorPublic,
    HandInitializeRequest,
    ProcedurePublic,
    RetractPublic,
    RetractRequest,
    RigPublic,
)
from app.server.services import rig

router = APIRouter(prefix="/rig", tags=["rig"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})


@router.get("", response_model=RigPublic)
async def read_rig_state(user: Viewer, services: ServicesDep) -> RigPublic:
    return rig.rig_state(services)


@router.post(
    "/hand/initialize",
    response_model=ProcedurePublic,
    status_code=202,
    responses={409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}},
)
def initialize_hand(body: HandInitializeRequest, user: Operator, request: Request, services: ServicesDep) -> ProcedurePublic:
    """The hand's initialisation: HSG first (the strain stop), HI (the finger runs to its stops),
    then the finger to its home counts. Once per power-up; the record is cleared first, so a
    failed or stopped initialisation leaves the hand "not initialised"."""
    return rig.initialize_hand(services, user, client_address(request))


@router.get("/retract", response_model=RetractPublic, responses={409: {"model": ErrorPublic}})
def review_retract(user: Operator, services: ServicesDep, speed_scale: SpeedScaleQuery = 1.0) -> RetractPublic:
    """What a retract would move now: the finger released to its home counts, the arm home from
    where it stopped; POST its ``sha256`` to run it."""
    return rig.review_retract(services, speed_scale)


@router.post(
    "/retract", response_model=ProcedurePublic, status_code=202, responses={409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}}
)
def run_retract(body: RetractRequest, user: Operator, request: Request, services: ServicesDep) -> ProcedurePublic:
    """Re-read the devices, recompile the retract and run it only if its hash is the one reviewed."""
    return rig.run_retract(services, body.plan_sha256, body.speed_scale, user, client_address(request))


@router.get("/procedures/{procedure_id}", response_model=ProcedurePublic, responses={404: {"model": ErrorPublic}})
async def read_procedure(procedure_id: PathId, user: Viewer, services: ServicesDep) -> ProcedurePublic:
    return rig.procedure(services, procedure_id)


@router.get(
    "/procedures/{procedure_id}/events",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "progress events until the procedure ends"},
        404: {"model": ErrorPublic},
    },
)
async def procedure_events(procedure_id: PathId, user: Viewer, services: ServicesDep) -> StreamingResponse:
    stored = rig.procedure(services, procedure_id).model_dump(mode="json")
    return progress_stream(services.board, "procedure", procedure_id, stored, services.settings.sse_max_duration_s)
