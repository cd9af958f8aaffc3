"""The store's changes of run and execution states: conditional UPDATEs checked against the
transition tables of ``app.server.states``.

``move_run`` and ``move_execution`` move a row still in one of ``sources`` to ``target`` and say
whether it moved: a row another writer moved first (a run cancelled while a worker took it, an
execution aborted at a restart) is left alone, the caller's race lost. A pair (source, target)
the table does not allow raises ``IllegalTransition`` before anything is written: such a call is
a bug, never a race.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Any

from sqlalchemy import update
from sqlalchemy.orm import Session

from app.server.models import ExecutionRow, RunRow
from app.server.states import (
    EXECUTION_INITIAL,
    EXECUTION_TRANSITIONS,
    RUN_INITIAL,
    RUN_TRANSITIONS,
    ExecutionState,
    RunState,
    check_transition,
)


def move_run(session: Session, run_id: int, sources: Collection[RunState], target: RunState, **values: Any) -> bool:
    """Move run ``run_id`` from any of ``sources`` to ``target`` (setting ``values`` too); False if it was in none."""
    for source in sources:
        check_transition("run", RUN_TRANSITIONS, RUN_INITIAL, source, target)
    statement = update(RunRow).where(RunRow.id == run_id, RunRow.state.in_(tuple(sources))).values(state=target, **values)
    return session.execute(statement).rowcount == 1


def move_execution(session: Session, execution_id: int, target: ExecutionState, **values: Any) -> bool:
    """Move execution ``execution_id`` from executing to ``target`` (setting ``values`` too); False if it had ended."""
    source = ExecutionState.EXECUTING
    check_transition("execution", EXECUTION_TRANSITIONS, EXECUTION_INITIAL, source, target)
    statement = update(ExecutionRow).where(ExecutionRow.id == execution_id, ExecutionRow.state == source).values(state=target, **values)
    return session.execute(statement).rowcount == 1
