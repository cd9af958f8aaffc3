"""Engines and sessions: SQLite (WAL, synchronous=FULL, BEGIN IMMEDIATE writes) or PostgreSQL.

The same SQLAlchemy 2 code serves both. On SQLite, two engines share the file: ``write`` opens
every transaction with ``BEGIN IMMEDIATE`` (a writer waits for the lock up front instead of failing
with SQLITE_BUSY on upgrade), ``read`` uses deferred transactions so readers run alongside a
writer in WAL mode. On PostgreSQL both names refer to one engine.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Engine, create_engine, event, text
from sqlalchemy.orm import Session, sessionmaker

log = logging.getLogger(__name__)

SQLITE_BUSY_TIMEOUT_MS = 5000
REQUIRED_SQLITE_PRAGMAS = {"journal_mode": "wal", "synchronous": 2, "foreign_keys": 1}


class DatabaseError(RuntimeError):
    """The database is unreachable or not configured as durability requires."""


@dataclass(frozen=True)
class Database:
    url: str
    write_engine: Engine
    read_engine: Engine
    write_sessions: sessionmaker[Session]
    read_sessions: sessionmaker[Session]

    @property
    def is_sqlite(self) -> bool:
        return self.write_engine.dialect.name == "sqlite"

    def dispose(self) -> None:
        self.write_engine.dispose()
        if self.read_engine is not self.write_engine:
            self.read_engine.dispose()


def _sqlite_engine(url: str, *, immediate: bool) -> Engine:
    engine = create_engine(
        url, connect_args={"check_same_thread": False, "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000}, pool_size=20, max_overflow=20,
    )

    @event.listens_for(engine, "connect")
    def _configure(dbapi_connection: Any, _record: Any) -> None:
        # Take transaction control away from pysqlite so the "begin" hook below decides.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA synchronous=FULL")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _begin(connection: Any) -> None:
        connection.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

    return engine


def open_database(url: str) -> Database:
    if url.startswith("sqlite"):
        write_engine = _sqlite_engine(url, immediate=True)
        read_engine = _sqlite_engine(url, immediate=False)
    else:
        write_engine = create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20)
        read_engine = write_engine
    return Database(
        url=url,
        write_engine=write_engine,
        read_engine=read_engine,
        write_sessions=sessionmaker(write_engine, expire_on_commit=False),
        read_sessions=sessionmaker(read_engine, expire_on_commit=False),
    )


def check_durability(database: Database) -> dict[str, Any]:
    """Read back the SQLite pragmas on a fresh connection; raise if any is not as required."""
    if not database.is_sqlite:
        with database.write_engine.connect() as connection:
            version = connection.execute(text("SHOW server_version")).scalar_one()
        return {"dialect": database.write_engine.dialect.name, "server_version": version}
    found: dict[str, Any] = {}
    with database.write_engine.connect() as connection:
        for name in REQUIRED_SQLITE_PRAGMAS:
            found[name] = connection.exec_driver_sql(f"PRAGMA {name}").scalar_one()
    wrong = {name: value for name, value in found.items() if str(value).lower() != str(REQUIRED_SQLITE_PRAGMAS[name])}
    if wrong:
        raise DatabaseError(f"SQLite pragmas not as required {REQUIRED_SQLITE_PRAGMAS}: found {wrong}")
    return found
