"""Runs: a scenario solved on the solve pool, its stored result (read frame by frame), cancel, and
showing it in the viewer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic_core import to_json
from sqlalchemy.orm import Session

from app.lazy_result import LazyResult
from app.results import ResultError, parse_result
from app.scenario import ScenarioError, parse_scenario
from app.server.audit import audit
from app.server.models import RunRow, ScenarioRow, utc_now
from app.server.principals import Principal
from app.server.schemas import ResultFrameList, ResultFrameSummary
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
    if run.state is not RunState.SOLVED or not run.has_result:
        raise conflict(f"run {run_id} has no result: it is {run.state}")
    return run


def result_of(services: Services, session: Session, run_id: int) -> tuple[RunRow, LazyResult]:
    """The run and its result, read frame by frame; ``CONFLICT`` saying why when it has none or it cannot be
    read (its files missing or damaged, its document no longer valid)."""
    run = solved(session, run_id)
    try:
        return run, services.results.open(run)
    except ResultError as error:
        raise conflict(str(error)) from None


def summary_file(services: Services, session: Session, run_id: int) -> Path | str:
    """The run's result document as stored: its summary's file, once the pair has been checked readable
    (``CONFLICT`` otherwise), or the version-1 document of a run solved before results were files, as it is."""
    run = solved(session, run_id)
    path = services.results.summary_path(run)
    if path is None:
        return run.result or ""
    result_of(services, session, run_id)
    return path


def frame_page(services: Services, session: Session, run_id: int, offset: int, limit: int) -> ResultFrameList:
    """Frames ``offset`` to ``offset + limit - 1`` of the run's result (their phase, parameter and events) and how many there are."""
    _, result = result_of(services, session, run_id)
    heads = result.heads[offset : offset + limit]
    return ResultFrameList(
        data=[
            ResultFrameSummary(index=offset + k, phase=head.phase, parameter=head.parameter, events=list(head.events))
            for k, head in enumerate(heads)
        ],
        count=result.n_frames,
    )


def frame_json(services: Services, session: Session, run_id: int, k: int) -> bytes:
    """Frame ``k`` of the run's result, whole, as the JSON text of a ``ResultFrameFields``; ``NOT_FOUND``
    naming k when the result has no such frame."""
    _, result = result_of(services, session, run_id)
    n = result.n_frames
    if k >= n:
        raise Refusal(Reason.NOT_FOUND, f"frame {k} not found: run {run_id}'s result has {n} frames" + (f" (0 to {n - 1})" if n else ""))
    try:
        frame, fields = result.frame(k), result.fields(k)
    except ResultError as error:
        raise conflict(f"run {run_id}'s result: {error}") from None
    contacts = [
        {"body": name, "node": contact.node, "mode": contact.mode, "force": contact.force}
        for name, body in frame.bodies.items()
        for contact in body.contacts
    ]
    head = to_json({"index": k, "phase": frame.phase, "parameter": frame.parameter, "events": frame.events, "contacts": contacts})
    return head[:-1] + b',"displacements":' + rows_json(fields.displacements) + b"}"


def rows_json(array: np.ndarray) -> bytes:
    """A (n, d) float64 array as a JSON array of its n rows, every number exactly (shortest round-trip form).

    Built from one flat list of the numbers rather than ``array.tolist()``'s n row lists: at 20k nodes those
    20k short-lived containers set off the interpreter's full garbage collections (180 ms each in the
    console) every few requests; numbers and strings are not collected."""
    n, d = array.shape
    if n == 0 or d == 0:
        return b"[]" if n == 0 else b"[" + b",".join([b"[]"] * n) + b"]"
    numbers = iter(to_json(array.ravel().tolist())[1:-1].split(b","))
    return b"[[" + b"],[".join(map(b",".join, zip(*[numbers] * d))) + b"]]"


def show_in_viewer(services: Services, session: Session, run_id: int) -> str:
    """Show the run's result on every viewer tab; the viewer's URL."""
    viewer = services.viewer
    if viewer is None:
        raise conflict("the viewer is not running (the server was started with --no-viewer)")
    run, _ = result_of(services, session, run_id)  # refused here, not in the viewer, if it cannot be read
    try:
        scenario = parse_scenario(run.scenario_document)
    except ScenarioError as error:
        raise conflict(f"run {run_id}'s scenario no longer parses: {error}") from None
    document = services.results.summary_path(run)
    # The viewer reads the files itself, frame by frame; a result kept in the row is passed parsed.
    viewer.show_result(scenario, document if document is not None else parse_result(run.result or ""), f"run {run_id}: {run.scenario_name}")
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
