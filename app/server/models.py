"""Tables (SQLAlchemy 2 declarative). API models live in ``schemas``: nothing here faces clients.

A run's and an execution's ``state`` is an enum of ``app.server.states`` stored as its string value.
The store accepts only the changes of state its transition tables allow: an ORM assignment of any
other raises ``IllegalTransition`` (``app.server.store`` applies the same tables to its UPDATE
statements), and a value outside the enum is refused when bound.
"""

from __future__ import annotations

import unicodedata
from datetime import datetime, timezone
from enum import StrEnum
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, validates

from app.server.states import (
    EXECUTION_INITIAL,
    EXECUTION_TRANSITIONS,
    RUN_INITIAL,
    RUN_TRANSITIONS,
    ExecutionState,
    RunState,
    check_transition,
)


def utc_now() -> datetime:
    return datetime.now(timezone.utc)


class UtcDateTime(TypeDecorator[datetime]):
    """Timezone-aware UTC datetimes on every backend (SQLite stores them naive)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column")
        return value.astimezone(timezone.utc)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value.astimezone(timezone.utc)


class StateType(TypeDecorator[StrEnum]):
    """A state enum stored as its value (``String(16)``); anything else is refused when bound."""

    impl = String(16)
    cache_ok = True

    def __init__(self, states: type[StrEnum]) -> None:
        super().__init__()
        self.states = states

    def process_bind_param(self, value: Any, dialect: Any) -> str | None:
        return None if value is None else self.states(value).value

    def process_result_value(self, value: Any, dialect: Any) -> StrEnum | None:
        return None if value is None else self.states(value)


class Base(DeclarativeBase):
    type_annotation_map = {datetime: UtcDateTime, dict[str, Any]: JSON}


ROLES = ("viewer", "planner", "operator", "admin")


def username_key(username: str) -> str:
    """The spelling-independent form of a username: NFKC, case folded, NFKC again (``ADMIN``, ``ａｄｍｉｎ`` → ``admin``)."""
    return unicodedata.normalize("NFKC", unicodedata.normalize("NFKC", username).casefold())


class User(Base):
    __tablename__ = "users"
    # Unique usernames after folding; NULL (any number of rows) only for an account migration 0003
    # found colliding with an older one: it has no key, so no login can reach it.
    __table_args__ = (Index("uq_users_username_key", "username_key", unique=True),)
    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    username_key: Mapped[str | None] = mapped_column(String(255))
    password_hash: Mapped[str] = mapped_column(String(255))
    role: Mapped[str] = mapped_column(String(16))
    must_change_password: Mapped[bool] = mapped_column(Boolean, default=False)
    disabled: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)

    @validates("username")
    def _fold_username(self, _name: str, username: str) -> str:
        self.username_key = username_key(username)
        return username


class Token(Base):
    __tablename__ = "tokens"
    id: Mapped[int] = mapped_column(primary_key=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    expires_at: Mapped[datetime] = mapped_column(index=True)
    revoked_at: Mapped[datetime | None]


class ScenarioRow(Base):
    __tablename__ = "scenarios"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(128), unique=True)
    document: Mapped[str] = mapped_column(Text)
    version: Mapped[int] = mapped_column(Integer, default=1)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    updated_at: Mapped[datetime] = mapped_column(default=utc_now)


class MeshRow(Base):
    __tablename__ = "meshes"
    id: Mapped[int] = mapped_column(primary_key=True)
    scenario_id: Mapped[int] = mapped_column(ForeignKey("scenarios.id", ondelete="CASCADE"), index=True)
    file_type: Mapped[str] = mapped_column(String(8))
    size_bytes: Mapped[int]
    sha256: Mapped[str] = mapped_column(String(64))
    vertex_count: Mapped[int]
    face_count: Mapped[int]
    bounds_m: Mapped[str] = mapped_column(Text)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utc_now)


class RunRow(Base):
    __tablename__ = "runs"
    id: Mapped[int] = mapped_column(primary_key=True)
    scenario_id: Mapped[int | None] = mapped_column(ForeignKey("scenarios.id", ondelete="SET NULL"), index=True)
    scenario_name: Mapped[str] = mapped_column(String(128))
    scenario_document: Mapped[str] = mapped_column(Text)
    state: Mapped[RunState] = mapped_column(StateType(RunState), index=True)
    phase: Mapped[str | None] = mapped_column(String(64))
    progress_fraction: Mapped[float] = mapped_column(Float, default=0.0)
    error: Mapped[str | None] = mapped_column(Text)
    # A run solved before migration 0006: its version-1 result document. Since: None, and the result is
    # the file pair named by result_path (relative to the data directory), its summary of result_sha256.
    result: Mapped[str | None] = mapped_column(Text)
    result_path: Mapped[str | None] = mapped_column(String(255))
    result_sha256: Mapped[str | None] = mapped_column(String(64))
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]

    @property
    def has_result(self) -> bool:
        return self.result_path is not None or self.result is not None

    @validates("state")
    def _check_state(self, _name: str, state: RunState) -> RunState:
        state = RunState(state)
        check_transition("run", RUN_TRANSITIONS, RUN_INITIAL, self.state, state)
        return state


class TrajectoryRow(Base):
    __tablename__ = "trajectories"
    __table_args__ = (UniqueConstraint("run_id", "sha256", name="uq_trajectories_run_sha256"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    mode: Mapped[str] = mapped_column(String(16))
    speed_m_s: Mapped[float]
    accel_m_s2: Mapped[float]
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    canonical_json: Mapped[str] = mapped_column(Text)
    rig: Mapped[str] = mapped_column(String(64))
    valid: Mapped[bool] = mapped_column(Boolean)
    report: Mapped[str] = mapped_column(Text)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(default=utc_now)


class ApprovalRow(Base):
    __tablename__ = "approvals"
    id: Mapped[int] = mapped_column(primary_key=True)
    trajectory_id: Mapped[int] = mapped_column(ForeignKey("trajectories.id", ondelete="CASCADE"), index=True)
    trajectory_sha256: Mapped[str] = mapped_column(String(64))
    plan_sha256: Mapped[str | None] = mapped_column(String(64))
    calibration_sha256: Mapped[str | None] = mapped_column(String(64))
    # The speed scale of the approved plan (its hash covers it); the execution recompiles with it.
    speed_scale: Mapped[float] = mapped_column(Float, default=1.0, server_default=text("1.0"))
    approved_by: Mapped[int] = mapped_column(ForeignKey("users.id"))
    created_at: Mapped[datetime] = mapped_column(default=utc_now)
    expires_at: Mapped[datetime]
    revoked_at: Mapped[datetime | None]
    revoked_by: Mapped[int | None] = mapped_column(ForeignKey("users.id"))


class ExecutionRow(Base):
    __tablename__ = "executions"
    __table_args__ = (
        # At most one execution per rig may be executing: the database enforces it.
        Index(
            "uq_executions_one_per_rig",
            "rig",
            unique=True,
            sqlite_where=text("state = 'executing'"),
            postgresql_where=text("state = 'executing'"),
        ),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    approval_id: Mapped[int] = mapped_column(ForeignKey("approvals.id"), unique=True)
    trajectory_id: Mapped[int] = mapped_column(ForeignKey("trajectories.id"), index=True)
    trajectory_sha256: Mapped[str] = mapped_column(String(64))
    rig: Mapped[str] = mapped_column(String(64))
    backend: Mapped[str] = mapped_column(String(16))
    state: Mapped[ExecutionState] = mapped_column(StateType(ExecutionState), index=True)
    segment_count: Mapped[int]
    segments_completed: Mapped[int] = mapped_column(Integer, default=0)
    phase: Mapped[str | None] = mapped_column(String(16))
    plan_sha256: Mapped[str | None] = mapped_column(String(64))
    calibration_sha256: Mapped[str | None] = mapped_column(String(64))
    speed_scale: Mapped[float] = mapped_column(Float, default=1.0, server_default=text("1.0"))
    detail: Mapped[str | None] = mapped_column(Text)
    started_by: Mapped[int] = mapped_column(ForeignKey("users.id"))
    started_at: Mapped[datetime] = mapped_column(default=utc_now)
    finished_at: Mapped[datetime | None]

    @validates("state")
    def _check_state(self, _name: str, state: ExecutionState) -> ExecutionState:
        state = ExecutionState(state)
        check_transition("execution", EXECUTION_TRANSITIONS, EXECUTION_INITIAL, self.state, state)
        return state


class IdempotencyRow(Base):
    __tablename__ = "idempotency_keys"
    __table_args__ = (UniqueConstraint("user_id", "key", name="uq_idempotency_user_key"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(String(255))
    fingerprint: Mapped[str] = mapped_column(String(64))
    status_code: Mapped[int]
    response: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utc_now, index=True)


class AuditRow(Base):
    """Append-only: the migration adds triggers that refuse UPDATE and DELETE on this table."""

    __tablename__ = "audit_events"
    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utc_now)
    actor_id: Mapped[int | None] = mapped_column(Integer)
    actor_name: Mapped[str | None] = mapped_column(String(64))
    action: Mapped[str] = mapped_column(String(64), index=True)
    target_type: Mapped[str | None] = mapped_column(String(32))
    target_id: Mapped[int | None] = mapped_column(Integer)
    outcome: Mapped[str] = mapped_column(String(16))
    detail: Mapped[str] = mapped_column(Text, default="{}")
    client: Mapped[str | None] = mapped_column(String(64))
