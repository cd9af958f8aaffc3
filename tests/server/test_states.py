"""The store refuses every change of a run's or an execution's state that its transition table does not
allow, through the ORM and through the store's UPDATEs alike, and leaves the row as it was."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import timedelta

import pytest
from sqlalchemy import text, update
from sqlalchemy.exc import StatementError

from app.server import migrate
from app.server.db import Database, open_database
from app.server.models import ApprovalRow, ExecutionRow, RunRow, TrajectoryRow, User, utc_now
from app.server.states import (
    EXECUTION_TRANSITIONS,
    RUN_TRANSITIONS,
    ExecutionState,
    IllegalTransition,
    RunState,
)
from app.server.store import move_execution, move_run

ILLEGAL_RUN = [(a, b) for a in RunState for b in RunState if b not in RUN_TRANSITIONS[a]]
LEGAL_RUN = [(a, b) for a in RunState for b in RUN_TRANSITIONS[a]]
ILLEGAL_EXECUTION = [(a, b) for a in ExecutionState for b in ExecutionState if b not in EXECUTION_TRANSITIONS[a]]
LEGAL_EXECUTION = [(a, b) for a in ExecutionState for b in EXECUTION_TRANSITIONS[a]]


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Iterator[tuple[Database, int, int]]:
    """A migrated store with one run and one execution (and the rows they need): (database, run id, execution id)."""
    database = open_database(f"sqlite:///{tmp_path_factory.mktemp('states') / 'store.sqlite3'}")
    migrate.upgrade(database)
    with database.write_sessions.begin() as session:
        user = User(username="operator", password_hash="x", role="operator")
        session.add(user)
        session.flush()
        run = RunRow(scenario_name="s", scenario_document="{}", state=RunState.QUEUED, created_by=user.id)
        session.add(run)
        session.flush()
        trajectory = TrajectoryRow(
            run_id=run.id,
            mode="per_interval",
            speed_m_s=0.01,
            accel_m_s2=0.1,
            sha256="0" * 64,
            canonical_json="{}",
            rig="simulated",
            valid=True,
            report="{}",
        )
        session.add(trajectory)
        session.flush()
        approval = ApprovalRow(
            trajectory_id=trajectory.id, trajectory_sha256="0" * 64, approved_by=user.id, expires_at=utc_now() + timedelta(hours=1)
        )
        session.add(approval)
        session.flush()
        execution = ExecutionRow(
            approval_id=approval.id,
            trajectory_id=trajectory.id,
            trajectory_sha256="0" * 64,
            rig="simulated",
            backend="simulated",
            state=ExecutionState.EXECUTING,
            segment_count=1,
            started_by=user.id,
        )
        session.add(execution)
        session.flush()
        ids = run.id, execution.id
    yield database, *ids
    database.dispose()


def force(database: Database, table: str, row_id: int, state: str) -> None:
    """Put a row in ``state`` behind the store's back (raw SQL), to start a transition from there."""
    with database.write_engine.begin() as connection:
        connection.execute(text(f"UPDATE {table} SET state = :state WHERE id = :id"), {"state": state, "id": row_id})


def stored(database: Database, table: str, row_id: int) -> str:
    with database.read_engine.connect() as connection:
        return connection.execute(text(f"SELECT state FROM {table} WHERE id = :id"), {"id": row_id}).scalar_one()


@pytest.mark.parametrize(("source", "target"), ILLEGAL_RUN, ids=[f"{a}->{b}" for a, b in ILLEGAL_RUN])
def test_an_illegal_run_transition_is_refused(store, source, target):
    database, run_id, _ = store
    force(database, "runs", run_id, source)
    with database.write_sessions.begin() as session, pytest.raises(IllegalTransition, match=f"run state {source} -> {target}"):
        session.get(RunRow, run_id).state = target
    with database.write_sessions.begin() as session, pytest.raises(IllegalTransition):
        move_run(session, run_id, (source,), target)
    assert stored(database, "runs", run_id) == source


@pytest.mark.parametrize(("source", "target"), ILLEGAL_EXECUTION, ids=[f"{a}->{b}" for a, b in ILLEGAL_EXECUTION])
def test_an_illegal_execution_transition_is_refused(store, source, target):
    database, _, execution_id = store
    force(database, "executions", execution_id, source)
    with database.write_sessions.begin() as session, pytest.raises(IllegalTransition, match=f"execution state {source} -> {target}"):
        session.get(ExecutionRow, execution_id).state = target
    if source is ExecutionState.EXECUTING:  # the store's UPDATE moves only executing executions
        with database.write_sessions.begin() as session, pytest.raises(IllegalTransition):
            move_execution(session, execution_id, target)
    assert stored(database, "executions", execution_id) == source


@pytest.mark.parametrize(("source", "target"), LEGAL_RUN, ids=[f"{a}->{b}" for a, b in LEGAL_RUN])
def test_a_legal_run_transition_is_stored_and_a_lost_race_changes_nothing(store, source, target):
    database, run_id, _ = store
    force(database, "runs", run_id, source)
    with database.write_sessions.begin() as session:
        assert move_run(session, run_id, (source,), target)
    assert stored(database, "runs", run_id) == target
    with database.write_sessions.begin() as session:
        assert not move_run(session, run_id, (source,), target)  # another writer moved it first
    force(database, "runs", run_id, source)
    with database.write_sessions.begin() as session:
        run = session.get(RunRow, run_id)
        run.state = target
        assert run.state is target
    assert stored(database, "runs", run_id) == target


@pytest.mark.parametrize(("source", "target"), LEGAL_EXECUTION, ids=[f"{a}->{b}" for a, b in LEGAL_EXECUTION])
def test_a_legal_execution_transition_is_stored(store, source, target):
    database, _, execution_id = store
    force(database, "executions", execution_id, source)
    with database.write_sessions.begin() as session:
        assert move_execution(session, execution_id, target, detail="done")
    assert stored(database, "executions", execution_id) == target


@pytest.mark.parametrize("state", [s for s in RunState if s is not RunState.QUEUED])
def test_a_new_run_starts_queued(state):
    with pytest.raises(IllegalTransition, match=f"run state a new row -> {state}"):
        RunRow(scenario_name="s", scenario_document="{}", state=state)


@pytest.mark.parametrize("state", [s for s in ExecutionState if s is not ExecutionState.EXECUTING])
def test_a_new_execution_starts_executing(state):
    with pytest.raises(IllegalTransition, match=f"execution state a new row -> {state}"):
        ExecutionRow(state=state)


def test_a_state_outside_the_enum_is_refused_when_bound(store):
    database, run_id, _ = store
    force(database, "runs", run_id, RunState.QUEUED)
    with pytest.raises(StatementError, match="'paused' is not a valid RunState"), database.write_sessions.begin() as session:
        session.execute(update(RunRow).where(RunRow.id == run_id).values(state="paused"))
    assert stored(database, "runs", run_id) == RunState.QUEUED
