"""Executions: start (the rules are ``app.server.services.executions``), list, read, live progress;
POST /stop (its own router) latches the rig and aborts everything."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Request
from fastapi.responses import JSONResponse, StreamingResponse
from sqlalchemy import Connection, bindparam, func, select

from app.server.deps import Operator, ServicesDep, Viewer, WriteSession, client_address
from app.server.models import ExecutionRow
from app.server.routes.common import PathId, first_or_404, progress_stream, public_columns
from app.server.schemas import ErrorPublic, ExecutionCreate, ExecutionList, ExecutionPublic
from app.server.services import executions

router = APIRouter(prefix="/executions", tags=["executions"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})

EXECUTION_PAGE = select(*public_columns(ExecutionRow, ExecutionPublic)).order_by(ExecutionRow.id.desc()).limit(100)
EXECUTION_COUNT = select(func.count()).select_from(ExecutionRow)
EXECUTION_STATUS = select(*public_columns(ExecutionRow, ExecutionPublic)).where(ExecutionRow.id == bindparam("id"))

IDEMPOTENCY_KEY_MAX = 255


@router.post(
    "",
    response_model=ExecutionPublic,
    status_code=201,
    responses={
        400: {"model": ErrorPublic},
        404: {"model": ErrorPublic},
        409: {"model": ErrorPublic},
        422: {"model": ErrorPublic},
    },
)
def start_execution(
    body: ExecutionCreate,
    user: Operator,
    request: Request,
    services: ServicesDep,
    session: WriteSession,
    idempotency_key: Annotated[
        str,
        Header(
            alias="Idempotency-Key",
            min_length=1,
            max_length=IDEMPOTENCY_KEY_MAX,
            description="a fresh random value per intended execution; the same key with the same request replays the response",
        ),
    ],
) -> JSONResponse:
    answer = executions.start(services, session, user, body, idempotency_key, client_address(request))
    headers = {"Idempotent-Replayed": "true"} if answer.replayed else None
    return JSONResponse(answer.document, status_code=answer.status_code, headers=headers)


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


@router.get(
    "/{execution_id}/events",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "progress events until the execution ends"},
        404: {"model": ErrorPublic},
    },
)
async def execution_events(execution_id: PathId, user: Viewer, services: ServicesDep) -> StreamingResponse:
    stored = (await services.database.read(execution_status, execution_id)).model_dump(mode="json")
    return progress_stream(services.board, "execution", execution_id, stored, services.settings.sse_max_duration_s)
