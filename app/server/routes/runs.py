"""Runs: solve a scenario in a worker process; status, live progress, result, cancel."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, Response, status
from fastapi.responses import StreamingResponse
from sqlalchemy import Connection, bindparam, func, select, update

from app.server.audit import audit
from app.server.deps import Planner, ReadSession, ServicesDep, Viewer, WriteSession, client_address
from app.server.models import RunRow, ScenarioRow, utc_now
from app.server.routes.common import PathId, first_or_404, get_or_404, progress_stream, public_columns
from app.results import ResultError, parse_result
from app.scenario import ScenarioError, parse_scenario
from app.server.schemas import ErrorPublic, ResultDocument, RunCreate, RunList, RunPublic, ScenarioDocument, ViewerLink
from app.viewer.commands import ShowResult
from app.server.workers.solver import QueueFull

router = APIRouter(prefix="/runs", tags=["runs"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})

RUN_PAGE = select(*public_columns(RunRow, RunPublic)).order_by(RunRow.id.desc()).limit(bindparam("limit")).offset(bindparam("offset"))
RUN_COUNT = select(func.count()).select_from(RunRow)
RUN_STATUS = select(*public_columns(RunRow, RunPublic)).where(RunRow.id == bindparam("id"))


@router.get("", response_model=RunList)
async def list_runs(
    user: Viewer, services: ServicesDep, limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
) -> RunList:
    return await services.database.read(run_page, limit, offset)


def run_page(connection: Connection, limit: int, offset: int) -> RunList:
    rows = connection.execute(RUN_PAGE, {"limit": limit, "offset": offset})
    return RunList(data=[RunPublic.model_validate(r) for r in rows], count=connection.scalar(RUN_COUNT) or 0)


@router.post("", response_model=RunPublic, status_code=202,
             responses={404: {"model": ErrorPublic}, 429: {"model": ErrorPublic}})
def start_run(body: RunCreate, user: Planner, request: Request, services: ServicesDep, session: WriteSession) -> RunRow:
    try:
        services.solver.reserve()
    except QueueFull as full:
        with session.begin():
            audit(session, "run.start", actor=user, outcome="refused", target_type="scenario", target_id=body.scenario_id,
                  client=client_address(request), reason=str(full))
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, str(full), headers={"Retry-After": "5"}) from None
    try:
        with session.begin():
            scenario = get_or_404(session, ScenarioRow, body.scenario_id, "scenario")
            run = RunRow(scenario_id=scenario.id, scenario_name=scenario.name, scenario_document=scenario.document,
                         state="queued", created_by=user.id)
            session.add(run)
            session.flush()
            audit(session, "run.start", actor=user, target_type="run", target_id=run.id, client=client_address(request),
                  scenario_id=scenario.id, scenario_version=scenario.version)
    except BaseException:
        services.solver.release()
        raise
    services.solver.submit(run.id, run.scenario_document, user.id)
    return run


@router.get("/{run_id}", response_model=RunPublic, responses={404: {"model": ErrorPublic}})
async def read_run(run_id: PathId, user: Viewer, services: ServicesDep) -> RunPublic:
    run = await services.database.read(run_status, run_id)
    live = services.board.read("run", run_id)
    if live is not None and run.state == "solving" and live[1].get("state") == "solving":
        run = run.model_copy(update={"phase": live[1].get("phase"), "progress_fraction": float(live[1].get("fraction") or 0.0)})
    return run


def run_status(connection: Connection, run_id: int) -> RunPublic:
    return RunPublic.model_validate(first_or_404(connection, RUN_STATUS, run_id, "run"))


@router.post("/{run_id}/view", response_model=ViewerLink, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def show_in_viewer(run_id: PathId, user: Viewer, services: ServicesDep, session: ReadSession) -> ViewerLink:
    """Show this run's result in the viewer (every open viewer tab follows); returns the viewer's URL."""
    if services.viewer is None:
        raise HTTPException(status.HTTP_409_CONFLICT, "the viewer is not running (the server was started with --no-viewer)")
    run = get_or_404(session, RunRow, run_id, "run")
    if run.state != "solved" or run.result is None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"run {run_id} has no result: it is {run.state}")
    try:
        scenario = parse_scenario(run.scenario_document)
    except ScenarioError as error:
        raise HTTPException(status.HTTP_409_CONFLICT, f"run {run_id}'s scenario no longer parses: {error}") from None
    try:
        result = parse_result(run.result)
    except ResultError as error:
        raise HTTPException(status.HTTP_409_CONFLICT, f"run {run_id}'s result no longer parses: {error}") from None
    services.viewer.session.submit(ShowResult(scenario, result, f"run {run_id}: {run.scenario_name}"))
    return ViewerLink(viewer_url=services.viewer_url)


@router.get("/{run_id}/result", response_model=ResultDocument, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def read_result(run_id: PathId, user: Viewer, session: ReadSession) -> Response:
    """The solver's result document (`ResultDocument`, docs/reference/scenario-format.md), exactly as stored."""
    run = get_or_404(session, RunRow, run_id, "run")
    if run.state != "solved" or run.result is None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"run {run_id} has no result: it is {run.state}")
    return Response(run.result, media_type="application/json")


@router.get("/{run_id}/scenario", response_model=ScenarioDocument, responses={404: {"model": ErrorPublic}})
def read_run_scenario(run_id: PathId, user: Viewer, session: ReadSession) -> dict[str, Any]:
    """The scenario exactly as it was when the run started."""
    return json.loads(get_or_404(session, RunRow, run_id, "run").scenario_document)


@router.post("/{run_id}/cancel", response_model=RunPublic, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def cancel_run(run_id: PathId, user: Planner, request: Request, services: ServicesDep, session: WriteSession) -> RunRow:
    with session.begin():
        run = get_or_404(session, RunRow, run_id, "run")
        if run.state not in ("queued", "solving"):
            audit(session, "run.cancel", actor=user, outcome="refused", target_type="run", target_id=run_id,
                  client=client_address(request), reason=f"run is {run.state}")
            refused = run.state
        else:
            refused = None
            session.execute(update(RunRow).where(RunRow.id == run_id, RunRow.state == "queued")
                            .values(state="cancelled", error="cancelled by request", finished_at=utc_now()))
            audit(session, "run.cancel", actor=user, target_type="run", target_id=run_id, client=client_address(request))
    if refused is not None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"run {run_id} is {refused}; only queued or solving runs can be cancelled")
    services.solver.cancel(run_id)
    with session.begin():
        return get_or_404(session, RunRow, run_id, "run")


@router.get("/{run_id}/events", response_class=StreamingResponse, responses={
    200: {"content": {"text/event-stream": {}}, "description": "progress events until the run ends"},
    404: {"model": ErrorPublic},
})
async def run_events(run_id: PathId, user: Viewer, services: ServicesDep) -> StreamingResponse:
    run = await services.database.read(run_status, run_id)
    stored = {"id": run.id, "state": run.state, "phase": run.phase, "fraction": run.progress_fraction, "error": run.error}
    return progress_stream(services.board, "run", run_id, stored, services.settings.sse_max_duration_s)
