"""Engines and sessions: SQLite (WAL, synchronous=FULL, BEGIN IMMEDIATE writes) or PostgreSQL.

The same SQLAlchemy 2 code serves both. On SQLite, two engines share the file: ``write`` opens
every transaction with ``BEGIN IMMEDIATE`` (a writer waits for the lock up front instead of failing
with SQLITE_BUSY on upgrade), ``read`` uses deferred transactions so readers run alongside a
writer in WAL mode. On PostgreSQL both names refer to one engine.

The hot reads (the token lookup, listings of public columns, status polls) go through
``Database.read``: Core statements built once, on a connection rather than an ORM session (the
session and building the statement per request cost ~10x the query), placed by ``read_placement``.
On SQLite they run on the event loop: in WAL mode a reader never waits for a writer, such a read
takes well under 0.1 ms, and the thread-pool hop it would otherwise need cost more CPU than the
query itself (measured: 590 → 1,030 req/s, 50 clients, from that alone). On a server database a
read is a network round trip, so there they run in the thread pool. Everything else (documents,
rarely used listings, every write) keeps ORM sessions and the thread pool on both.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Concatenate, Literal, ParamSpec, TypeVar

from anyio import to_thread

from sqlalchemy import Connection, Engine, create_engine, event, text
from sqlalchemy.orm import Session, sessionmaker

log = logging.getLogger(__name__)

SQLITE_BUSY_TIMEOUT_MS = 5000
REQUIRED_SQLITE_PRAGMAS = {"journal_mode": "wal", "synchronous": 2, "foreign_keys": 1}
ReadPlacement = Literal["event_loop", "thread_pool"]
Arguments = ParamSpec("Arguments")
Found = TypeVar("Found")


class DatabaseError(RuntimeError):
    """The database is unreachable or not configured as durability requires."""


@dataclass(frozen=True)
class Database:
    url: str
    write_engine: Engine
    read_engine: Engine
    write_sessions: sessionmaker[Session]
    read_sessions: sessionmaker[Session]
    read_placement: ReadPlacement

    async def read(
        self, query: Callable[Concatenate[Connection, Arguments], Found], *args: Arguments.args, **kwargs: Arguments.kwargs
    ) -> Found:
        """``query(connection, *args, **kwargs)`` in a read transaction of its own, placed by ``read_placement``.

        Its statements share one read transaction (on SQLite one snapshot); it returns plain values
        or public models, and the connection goes back to the pool when it returns.
        """
        if self.read_placement == "event_loop":
            return self._read(query, *args, **kwargs)
        return await to_thread.run_sync(lambda: self._read(query, *args, **kwargs))

    def _read(self, query: Callable[Concatenate[Connection, Arguments], Found], *args: Arguments.args, **kwargs: Arguments.kwargs) -> Found:
        with self.read_engine.connect() as connection:
            return query(connection, *args, **kwargs)

    @property
    def is_sqlite(self) -> bool:
        return self.write_engine.dialect.name == "sqlite"

    def dispose(self) -> None:
        self.write_engine.dispose()
        if self.read_engine is not self.write_engine:
            self.read_engine.dispose()


def _sqlite_engine(url: str, *, immediate: bool) -> Engine:
    engine = create_engine(
        url,
        connect_args={"check_same_thread": False, "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000},
        pool_size=20,
        max_overflow=20,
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
        read_placement="event_loop" if url.startswith("sqlite") else "thread_pool",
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
