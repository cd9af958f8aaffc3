"""Runs: a scenario solved on the solve pool, its stored result, cancel, and showing it in the viewer."""

from __future__ import annotations

from sqlalchemy.orm import Session

from app.results import ResultError, parse_result
from app.scenario import ScenarioError, parse_scenario
from app.server.audit import audit
from app.server.models import RunRow, ScenarioRow, utc_now
from app.server.principals import Principal
from app.server.services import Services
from app.server.services.refusals import Reason, Refusal, conflict, found
from app.server.states import RunState
from app.server.store import move_run
from app.solve_pool import QueueFull

QUEUE_FULL_RETRY_AFTER_S = 5


def start(services: Services, session: Session, scenario_id: int, user: Principal, client: str) -> RunRow:
    """Queue a run of the scenario as it is now; ``BUSY`` (audited, nothing written) when the solver queue is full."""
    try:
        services.solver.reserve()
    except QueueFull as full:
        with session.begin():
            audit(
                session,
                "run.start",
                actor=user,
                outcome="refused",
                target_type="scenario",
                target_id=scenario_id,
                client=client,
                reason=str(full),
            )
        raise Refusal(Reason.BUSY, str(full), retry_after_s=QUEUE_FULL_RETRY_AFTER_S) from None
    try:
        with session.begin():
            scenario = found(session, ScenarioRow, scenario_id, "scenario")
            run = RunRow(
                scenario_id=scenario.id,
                scenario_name=scenario.name,
                scenario_document=scenario.document,
                state=RunState.QUEUED,
                created_by=user.id,
            )
            session.add(run)
            session.flush()
            audit(
                session,
                "run.start",
                actor=user,
                target_type="run",
                target_id=run.id,
                client=client,
                scenario_id=scenario.id,
                scenario_version=scenario.version,
            )
    except BaseException:
        services.solver.release()
        raise
    services.solver.submit(run.id, run.scenario_document)
    return run


def solved(session: Session, run_id: int) -> RunRow:
    """The run if it has a result; ``CONFLICT`` saying what it is otherwise."""
    run = found(session, RunRow, run_id, "run")
    if run.state is not RunState.SOLVED or run.result is None:
        raise conflict(f"run {run_id} has no result: it is {run.state}")
    return run


def show_in_viewer(services: Services, session: Session, run_id: int) -> str:
    """Show the run's result on every viewer tab; the viewer's URL."""
    viewer = services.viewer
    if viewer is None:
        raise conflict("the viewer is not running (the server was started with --no-viewer)")
    run = solved(session, run_id)
    try:
        scenario = parse_scenario(run.scenario_document)
    except ScenarioError as error:
        raise conflict(f"run {run_id}'s scenario no longer parses: {error}") from None
    try:
        result = parse_result(run.result or "")
    except ResultError as error:
        raise conflict(f"run {run_id}'s result no longer parses: {error}") from None
    viewer.show_result(scenario, result, f"run {run_id}: {run.scenario_name}")
    return viewer.url


def cancel(services: Services, session: Session, run_id: int, user: Principal, client: str) -> RunRow:
    """Cancel a queued run at once, a solving one by killing its worker; refused (audited) once it has ended."""
    with session.begin():
        run = found(session, RunRow, run_id, "run")
        if run.state not in (RunState.QUEUED, RunState.SOLVING):
            audit(
                session,
                "run.cancel",
                actor=user,
                outcome="refused",
                target_type="run",
                target_id=run_id,
                client=client,
                reason=f"run is {run.state}",
            )
            refused = run.state
        else:
            refused = None
            move_run(session, run_id, (RunState.QUEUED,), RunState.CANCELLED, error="cancelled by request", finished_at=utc_now())
            audit(session, "run.cancel", actor=user, target_type="run", target_id=run_id, client=client)
    if refused is not None:
        raise conflict(f"run {run_id} is {refused}; only queued or solving runs can be cancelled")
    services.solver.cancel(run_id)
    with session.begin():
        return found(session, RunRow, run_id, "run")
