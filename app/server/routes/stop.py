"""STOP: accepted from any client that reaches the console, token or not; never rate-limited.

POST /stop latches the rig and aborts everything from the event loop and the stop threads, never
behind the shared thread pool, password hashing or the store; its audit row (with the user, when
a valid token came with it) is written after the answer. The same STOP is served on a port of its
own (``app.server.stop_lane``; GET /stop/lane tells where), which does not queue behind this
event loop. GET /stop shows the latch; an operator clears it with a reason (POST /stop/clear),
after which executions may start again.
"""

from __future__ import annotations

import logging

from fastapi import APIRouter, BackgroundTasks, HTTPException, Request, status
from starlette.concurrency import run_in_threadpool

from app.server.audit import audit
from app.server.deps import Operator, ServicesDep, Viewer, WriteSession, client_address, token_principal
from app.server.schemas import ErrorPublic, StopClear, StopLanePublic, StopPublic, StopStatePublic
from app.server.services import Services
from app.server.stop_lane import stop_answer
from app.server.stop_latch import StopRecord
from app.server.workers.execution import StopOutcome

log = logging.getLogger(__name__)

router = APIRouter(tags=["stop"])


@router.post("/stop", response_model=StopPublic)
async def stop(request: Request, services: ServicesDep, background: BackgroundTasks) -> StopPublic:
    client = client_address(request)
    outcome = await services.executions.emergency_stop(client)
    background.add_task(audit_stop, services, outcome, client, request.headers.get("authorization"))
    return StopPublic(**stop_answer(outcome))


@router.get("/stop/lane", response_model=StopLanePublic)
async def stop_lane(services: ServicesDep) -> StopLanePublic:
    """Where STOP's own listener is (no token: the console's STOP button needs it before login)."""
    return StopLanePublic(url=services.stop_lane.url if services.stop_lane else None)


async def audit_stop(services: Services, outcome: StopOutcome, client: str, authorization: str | None) -> None:
    """After the answer: who stopped (the token's user, if valid), from where, and what stopped."""
    user = await token_principal(services, authorization)

    def write() -> None:
        with services.database.write_sessions.begin() as session:
            audit(session, "stop", actor=user, actor_name=None if user else "anonymous",
                  outcome="ok" if outcome.devices_stopped else "failed", client=client, stop_id=outcome.record.stop_id,
                  executions=outcome.stopped_execution_ids, device_error=outcome.device_error,
                  latch_durable=outcome.latch_durable)

    await run_in_threadpool(write)


@router.get("/stop", response_model=StopStatePublic, responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})
async def stop_state(user: Viewer, services: ServicesDep) -> StopStatePublic:
    return stop_state_public(services.executions.latch.record)


@router.post("/stop/clear", response_model=StopStatePublic, responses={
    401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}, 409: {"model": ErrorPublic},
})
def clear_stop(body: StopClear, user: Operator, request: Request, services: ServicesDep, session: WriteSession) -> StopStatePublic:
    latch = services.executions.latch
    refusal = None
    if not latch.record.engaged:
        refusal = "the rig is not stopped"
    elif active := services.executions.active_ids():
        refusal = f"execution(s) {active} are still stopping; clear once they have ended"
    with session.begin():
        record = latch.clear(user.username, body.reason) if refusal is None else None
        if record is None and refusal is None:
            refusal = f"a new stop ({latch.record.describe()}) arrived while clearing"
        if record is not None:
            audit(session, "stop.clear", actor=user, client=client_address(request), stop_id=record.stop_id, reason=body.reason)
        else:
            audit(session, "stop.clear", actor=user, outcome="refused", client=client_address(request), reason=refusal)
    if refusal is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, refusal)
    log.warning("stop latch %d cleared by %s: %s", record.stop_id, user.username, body.reason)
    return stop_state_public(record)


def stop_state_public(record: StopRecord) -> StopStatePublic:
    return StopStatePublic(
        engaged=record.engaged, stop_id=record.stop_id or None, stopped_at=record.stopped_at, stopped_from=record.stopped_from,
        cleared_at=record.cleared_at, cleared_by=record.cleared_by, clear_reason=record.clear_reason,
    )
