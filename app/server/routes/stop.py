"""STOP: accepted from any client that reaches the console, token or not; never rate-limited.

POST /stop latches the rig and aborts everything from the event loop and the stop threads, never
behind the shared thread pool, password hashing or the store; its audit row (with the user, when
a valid token came with it) is written after the answer. The same STOP is served on a port of its
own (``app.server.stop_lane``; GET /stop/lane tells where), which does not queue behind this
event loop. GET /stop shows the latch; an operator clears it with a reason (POST /stop/clear),
after which executions may start again.
"""

from __future__ import annotations

from fastapi import APIRouter, BackgroundTasks, Request
from starlette.concurrency import run_in_threadpool

from app.server.deps import Operator, ServicesDep, Viewer, WriteSession, client_address, token_principal
from app.server.schemas import ErrorPublic, StopClear, StopLanePublic, StopPublic, StopStatePublic
from app.server.services import Services
from app.server.services import stop as stop_rules
from app.server.stop_lane import stop_answer
from app.server.stop_latch import StopRecord
from app.server.workers.execution import StopOutcome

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
    """After the answer (of this route or of the STOP lane): the audit row, with the token's user if it is valid."""
    user = await token_principal(services, authorization)
    await run_in_threadpool(stop_rules.record_stop, services, outcome, client, user)


@router.get("/stop", response_model=StopStatePublic, responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})
async def stop_state(user: Viewer, services: ServicesDep) -> StopStatePublic:
    return stop_state_public(services.executions.latch.record)


@router.post(
    "/stop/clear",
    response_model=StopStatePublic,
    responses={
        401: {"model": ErrorPublic},
        403: {"model": ErrorPublic},
        409: {"model": ErrorPublic},
    },
)
def clear_stop(body: StopClear, user: Operator, request: Request, services: ServicesDep, session: WriteSession) -> StopStatePublic:
    return stop_state_public(stop_rules.clear(services, session, body.reason, user, client_address(request)))


def stop_state_public(record: StopRecord) -> StopStatePublic:
    return StopStatePublic(
        engaged=record.engaged,
        stop_id=record.stop_id or None,
        stopped_at=record.stopped_at,
        stopped_from=record.stopped_from,
        cleared_at=record.cleared_at,
        cleared_by=record.cleared_by,
        clear_reason=record.clear_reason,
    )
