"""The states of a solver run and of a hardware execution, and the changes between them the store
accepts (``app.server.models`` and ``app.server.store`` enforce them; the API publishes the enums)."""

from __future__ import annotations

from collections.abc import Mapping
from enum import StrEnum
from typing import Any


class RunState(StrEnum):
    """Where a solver run is: waiting for a worker, solving, or ended (solved, failed, cancelled)."""

    QUEUED = "queued"
    SOLVING = "solving"
    SOLVED = "solved"
    FAILED = "failed"
    CANCELLED = "cancelled"


RUN_INITIAL = RunState.QUEUED
RUN_TRANSITIONS: Mapping[RunState, frozenset[RunState]] = {
    # failed from queued: the server restarted before a worker took it, or the pool broke.
    RunState.QUEUED: frozenset({RunState.SOLVING, RunState.CANCELLED, RunState.FAILED}),
    RunState.SOLVING: frozenset({RunState.SOLVED, RunState.FAILED, RunState.CANCELLED}),
    RunState.SOLVED: frozenset(),
    RunState.FAILED: frozenset(),
    RunState.CANCELLED: frozenset(),
}


class ExecutionState(StrEnum):
    """Where a hardware execution is: executing (created as such, at most one per rig), or ended."""

    EXECUTING = "executing"
    SUCCEEDED = "succeeded"
    ABORTED = "aborted"
    FAILED = "failed"


# The store's unique index allows one executing execution per rig.
EXECUTION_INITIAL = ExecutionState.EXECUTING
EXECUTION_TRANSITIONS: Mapping[ExecutionState, frozenset[ExecutionState]] = {
    ExecutionState.EXECUTING: frozenset({ExecutionState.SUCCEEDED, ExecutionState.ABORTED, ExecutionState.FAILED}),
    ExecutionState.SUCCEEDED: frozenset(),
    ExecutionState.ABORTED: frozenset(),
    ExecutionState.FAILED: frozenset(),
}


class IllegalTransition(ValueError):
    """A change of a run's or an execution's state that its transition table does not allow
    (``source`` None: a new row created in a state other than the initial one)."""

    def __init__(self, kind: str, source: StrEnum | None, target: StrEnum) -> None:
        self.kind = kind
        self.source = source
        self.target = target
        begin = "a new row" if source is None else source.value
        super().__init__(f"{kind} state {begin} -> {target.value} is not allowed")


def check_transition(kind: str, table: Mapping[Any, frozenset[Any]], initial: StrEnum, source: StrEnum | None, target: StrEnum) -> None:
    """``IllegalTransition`` unless ``table`` allows ``source`` -> ``target`` (a new row: only ``initial``)."""
    allowed = {initial} if source is None else table[source]
    if target not in allowed:
        raise IllegalTransition(kind, source, target)
