"""Schema migrations on a populated store, and the purge of expired tokens and idempotency keys."""

from __future__ import annotations

import sqlite3
from datetime import timedelta
from pathlib import Path

import pytest
from sqlalchemy import func, inspect, select

from app.server import migrate
from app.server.db import open_database
from app.server.housekeeping import purge_expired
from app.server.models import AuditRow, Base, IdempotencyRow, Token, User, utc_now
from tests.server.console import console, fast_settings

EXPIRY_INDEXES = {("tokens", "ix_tokens_expires_at"), ("idempotency_keys", "ix_idempotency_keys_created_at")}


def row_counts(path: Path) -> dict[str, int]:
    with sqlite3.connect(path) as connection:
        return {table: connection.execute(f'SELECT count(*) FROM "{table}"').fetchone()[0] for table in Base.metadata.tables}


def indexes(database) -> set[tuple[str, str]]:  # type: ignore[no-untyped-def]
    with database.read_engine.connect() as connection:
        found = inspect(connection)
        return {(table, index["name"]) for table in Base.metadata.tables for index in found.get_indexes(table)}


@pytest.fixture(scope="module")
def populated_store(tmp_path_factory) -> Path:
    """A store after the whole workflow: users, tokens, scenarios, a solved run, trajectory, approval, execution."""
    data = tmp_path_factory.mktemp("populated") / "data"
    with console(fast_settings(data)) as running:
        running.user("planner")
        run_id = running.solved_run()
        trajectory = running.trajectory(run_id, mode="per_interval", speed_m_s=0.01)
        approval = running.approve(trajectory).json()
        execution = running.execute(approval["id"], trajectory["sha256"], "key-migrations").json()
        assert running.wait_execution(execution["id"])["state"] == "succeeded"
    return data / "softgrasp.sqlite3"


PLAN_COLUMNS = {
    ("approvals", "plan_sha256"),
    ("approvals", "calibration_sha256"),
    ("executions", "plan_sha256"),
    ("executions", "calibration_sha256"),
    ("executions", "phase"),
}
SPEED_COLUMNS = {("approvals", "speed_scale"), ("executions", "speed_scale")}
RESULT_COLUMNS = {("runs", "result_path"), ("runs", "result_sha256")}


def columns(database) -> set[tuple[str, str]]:
    with database.read_engine.connect() as connection:
        found = inspect(connection)
        return {(table, column["name"]) for table in ("approvals", "executions", "runs") for column in found.get_columns(table)}


def test_downgrade_one_revision_and_upgrade_again_lose_no_rows(populated_store, tmp_path):
    copy = tmp_path / "copy.sqlite3"
    with sqlite3.connect(populated_store) as source, sqlite3.connect(copy) as target:
        source.backup(target)
    before = row_counts(copy)
    assert all(
        before[table] > 0
        for table in ("users", "tokens", "runs", "trajectories", "approvals", "executions", "idempotency_keys", "audit_events")
    )
    database = open_database(f"sqlite:///{copy}")
    head = migrate.head_revision()
    try:
        assert migrate.current_revision(database) == head == "0006"
        assert EXPIRY_INDEXES <= indexes(database) and PLAN_COLUMNS | SPEED_COLUMNS | RESULT_COLUMNS <= columns(database)
        # A run solved at 0006 keeps its result in files, named in its row: none of it is in the row.
        with sqlite3.connect(copy) as connection:
            paths = connection.execute("SELECT id, result, result_path, result_sha256 FROM runs WHERE state = 'solved'").fetchall()
        assert paths and all(result is None and path == f"results/run-{id_}.json" and len(sha) == 64 for id_, result, path, sha in paths)
        migrate.downgrade(database, "-1")
        assert migrate.current_revision(database) == "0005"
        assert row_counts(copy) == before and not RESULT_COLUMNS & columns(database) and SPEED_COLUMNS <= columns(database)
        migrate.upgrade(database, "0006")
        assert RESULT_COLUMNS <= columns(database)
        migrate.downgrade(database, "0005")
        migrate.downgrade(database, "-1")
        assert migrate.current_revision(database) == "0004"
        assert row_counts(copy) == before and not SPEED_COLUMNS & columns(database) and PLAN_COLUMNS <= columns(database)
        migrate.downgrade(database, "-1")
        assert migrate.current_revision(database) == "0003"
        assert row_counts(copy) == before and not PLAN_COLUMNS & columns(database)
        assert ("executions", "uq_executions_one_per_rig") in indexes(database)
        migrate.downgrade(database, "0001")
        assert migrate.current_revision(database) == "0001"
        assert row_counts(copy) == before
        assert not EXPIRY_INDEXES & indexes(database)
        migrate.upgrade(database)
        assert migrate.current_revision(database) == head
        assert row_counts(copy) == before
        assert EXPIRY_INDEXES <= indexes(database) and PLAN_COLUMNS | SPEED_COLUMNS | RESULT_COLUMNS <= columns(database)
        assert ("executions", "uq_executions_one_per_rig") in indexes(database)
    finally:
        database.dispose()
    with sqlite3.connect(copy) as connection, pytest.raises(sqlite3.IntegrityError, match="append-only"):
        connection.execute("UPDATE audit_events SET outcome = 'ok'")  # the triggers survived both migrations
    with sqlite3.connect(copy) as connection:
        assert connection.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert connection.execute("PRAGMA foreign_key_check").fetchall() == []


def test_purge_deletes_only_expired_tokens_and_old_idempotency_keys(tmp_path):
    database = open_database(f"sqlite:///{tmp_path / 'store.sqlite3'}")
    try:
        migrate.upgrade(database)
        now = utc_now()
        with database.write_sessions.begin() as session:
            user = User(username="u", password_hash="x", role="viewer")
            session.add(user)
            session.flush()
            session.add_all(
                [
                    Token(token_sha256="a" * 64, user_id=user.id, expires_at=now - timedelta(seconds=1)),
                    Token(token_sha256="b" * 64, user_id=user.id, expires_at=now + timedelta(hours=1)),
                    IdempotencyRow(
                        user_id=user.id, key="old", fingerprint="f", status_code=201, response="{}", created_at=now - timedelta(hours=25)
                    ),
                    IdempotencyRow(
                        user_id=user.id, key="new", fingerprint="f", status_code=201, response="{}", created_at=now - timedelta(hours=23)
                    ),
                ]
            )
        purged = purge_expired(database, now, idempotency_ttl_s=24 * 3600)
        assert (purged.tokens, purged.idempotency_keys) == (1, 1)
        with database.read_sessions() as session:
            assert session.scalars(select(Token.token_sha256)).all() == ["b" * 64]
            assert session.scalars(select(IdempotencyRow.key)).all() == ["new"]
            audit = session.scalars(select(AuditRow).where(AuditRow.action == "housekeeping.purge")).one()
            assert '"idempotency_keys": 1' in audit.detail and '"tokens": 1' in audit.detail
        again = purge_expired(database, now, idempotency_ttl_s=24 * 3600)
        assert (again.tokens, again.idempotency_keys) == (0, 0)
        with database.read_sessions() as session:
            assert session.scalar(select(func.count()).select_from(AuditRow)) == 1  # nothing purged, nothing audited
    finally:
        database.dispose()
