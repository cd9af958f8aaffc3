"""Runs: solve a scenario in a worker process (the rules are ``app.server.services.runs``); status,
live progress, result (its summary, its frames page by page, one frame whole), cancel, show in the viewer."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse, StreamingResponse
from sqlalchemy import Connection, bindparam, func, select

from app.server.deps import Planner, ReadSession, ServicesDep, Viewer, WriteSession, client_address
from app.server.models import RunRow
from app.server.routes.common import FrameIndex, PathId, first_or_404, progress_stream, public_columns
from app.server.schemas import (
    FRAME_PAGE_MAX,
    ErrorPublic,
    ResultDocument,
    ResultFrameFields,
    ResultFrameList,
    RunCreate,
    RunList,
    RunPublic,
    ScenarioDocument,
    ViewerLink,
)
from app.server.services import runs
from app.server.services.refusals import found
from app.server.states import RunState

router = APIRouter(prefix="/runs", tags=["runs"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})

RUN_PAGE = select(*public_columns(RunRow, RunPublic)).order_by(RunRow.id.desc()).limit(bindparam("limit")).offset(bindparam("offset"))
RUN_COUNT = select(func.count()).select_from(RunRow)
RUN_STATUS = select(*public_columns(RunRow, RunPublic)).where(RunRow.id == bindparam("id"))


@router.get("", response_model=RunList)
async def list_runs(
    user: Viewer,
    services: ServicesDep,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
) -> RunList:
    return await services.database.read(run_page, limit, offset)


def run_page(connection: Connection, limit: int, offset: int) -> RunList:
    rows = connection.execute(RUN_PAGE, {"limit": limit, "offset": offset})
    return RunList(data=[RunPublic.model_validate(r) for r in rows], count=connection.scalar(RUN_COUNT) or 0)


@router.post("", response_model=RunPublic, status_code=202, responses={404: {"model": ErrorPublic}, 429: {"model": ErrorPublic}})
def start_run(body: RunCreate, user: Planner, request: Request, services: ServicesDep, session: WriteSession) -> RunRow:
    return runs.start(services, session, body.scenario_id, user, client_address(request))


@router.get("/{run_id}", response_model=RunPublic, responses={404: {"model": ErrorPublic}})
async def read_run(run_id: PathId, user: Viewer, services: ServicesDep) -> RunPublic:
    run = await services.database.read(run_status, run_id)
    live = services.board.read("run", run_id)
    if live is not None and run.state is RunState.SOLVING and live[1].get("state") == RunState.SOLVING:
        run = run.model_copy(update={"phase": live[1].get("phase"), "progress_fraction": float(live[1].get("fraction") or 0.0)})
    return run


def run_status(connection: Connection, run_id: int) -> RunPublic:
    return RunPublic.model_validate(first_or_404(connection, RUN_STATUS, run_id, "run"))


@router.post("/{run_id}/view", response_model=ViewerLink, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def show_in_viewer(run_id: PathId, user: Viewer, services: ServicesDep, session: ReadSession) -> ViewerLink:
    """Show this run's result in the viewer (every open viewer tab follows); returns the viewer's URL."""
    return ViewerLink(viewer_url=runs.show_in_viewer(services, session, run_id))


@router.get("/{run_id}/result", response_model=ResultDocument, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def read_result(run_id: PathId, user: Viewer, services: ServicesDep, session: ReadSession) -> Response:
    """The solver's result document (`ResultDocument`, docs/reference/scenario-format.md), exactly as stored:
    the summary (`"schema": 2`, no per-frame fields: read them with `GET .../frames/{k}`), or for a run solved
    before results were files its version-1 document. 409 if the run has no result, or its files are missing
    or damaged (the detail says which and how)."""
    stored = runs.summary_file(services, session, run_id)
    if isinstance(stored, str):
        return Response(stored, media_type="application/json")
    return FileResponse(stored, media_type="application/json")


@router.get("/{run_id}/frames", response_model=ResultFrameList, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def list_result_frames(
    run_id: PathId,
    user: Viewer,
    services: ServicesDep,
    session: ReadSession,
    limit: Annotated[int, Query(ge=1, le=FRAME_PAGE_MAX)] = 100,
    offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
) -> ResultFrameList:
    """The frames of the run's result, `limit` (at most 1000) from `offset`: each one's index, phase, parameter
    and events; `count` is how many there are. 409 as for the result."""
    return runs.frame_page(services, session, run_id, offset, limit)


@router.get("/{run_id}/frames/{k}", response_model=ResultFrameFields, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def read_result_frame(run_id: PathId, k: FrameIndex, user: Viewer, services: ServicesDep, session: ReadSession) -> Response:
    """Frame k of the run's result, whole: its displacement field, one row per mesh node, exactly as in the
    result store, and its contacts (body, node, stick or slide, force). 404 naming k when the result has
    fewer frames; 409 as for the result."""
    return Response(runs.frame_json(services, session, run_id, k), media_type="application/json")


@router.get("/{run_id}/scenario", response_model=ScenarioDocument, responses={404: {"model": ErrorPublic}})
def read_run_scenario(run_id: PathId, user: Viewer, session: ReadSession) -> dict[str, Any]:
    """The scenario exactly as it was when the run started."""
    return json.loads(found(session, RunRow, run_id, "run").scenario_document)


@router.post("/{run_id}/cancel", response_model=RunPublic, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def cancel_run(run_id: PathId, user: Planner, request: Request, services: ServicesDep, session: WriteSession) -> RunRow:
    return runs.cancel(services, session, run_id, user, client_address(request))


@router.get(
    "/{run_id}/events",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "progress events until the run ends"},
        404: {"model": ErrorPublic},
    },
)
async def run_events(run_id: PathId, user: Viewer, services: ServicesDep) -> StreamingResponse:
    run = await services.database.read(run_status, run_id)
    stored = {"id": run.id, "state": run.state, "phase": run.phase, "fraction": run.progress_fraction, "error": run.error}
    return progress_stream(services.board, "run", run_id, stored, services.settings.sse_max_duration_s)
