"""Passwords (Argon2id through pwdlib) and opaque bearer tokens (stored only as SHA-256).

Each Argon2 hash costs ``argon2_memory_kib`` of memory and tens to hundreds of milliseconds of a
core. Requests hash on a pool of their own (``password_hash_workers`` threads) and never in
Starlette's shared thread pool, and at most ``password_hash_max_pending`` hashes may be running or
queued at once: beyond that a request is refused at once (``PasswordHashingBusy``, a 429), so a
login flood neither occupies the threads other routes need nor builds an unbounded queue.
"""

from __future__ import annotations

import asyncio
import hashlib
import secrets
import string
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

from pwdlib import PasswordHash
from pwdlib.hashers.argon2 import Argon2Hasher
from sqlalchemy import update
from sqlalchemy.orm import Session

from app.server.models import Token, utc_now
from app.server.settings import ServerSettings

TOKEN_BYTES = 32
ONE_TIME_PASSWORD_LENGTH = 20
PASSWORD_ALPHABET = string.ascii_letters + string.digits


Hashed = TypeVar("Hashed")


class PasswordHashingBusy(RuntimeError):
    """``max_pending`` hashes are already running or queued: refused without hashing."""

    retry_after_s = 1


class Passwords:
    """Argon2id at the configured cost; ``dummy_hash`` equalises unknown-user timing.

    ``hash`` and ``verify`` run in the caller's thread (start-up, ``softgrasp user add``); requests
    await ``hash_in_pool`` and ``verify_in_pool``, which run them on the bounded pool.
    """

    def __init__(self, hasher: PasswordHash, dummy_hash: str, *, workers: int, max_pending: int) -> None:
        self.hasher = hasher
        self.dummy_hash = dummy_hash
        self.max_pending = max_pending
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="argon2")
        self._pending = 0
        self._lock = threading.Lock()

    def hash(self, password: str) -> str:
        return self.hasher.hash(password)

    def verify(self, password: str, password_hash: str | None) -> bool:
        """Always runs one Argon2 verification, also for an unknown user (``password_hash`` None)."""
        matched = self.hasher.verify(password, password_hash or self.dummy_hash)
        return matched and password_hash is not None

    async def hash_in_pool(self, password: str) -> str:
        return await self._in_pool(self.hash, password)

    async def verify_in_pool(self, password: str, password_hash: str | None) -> bool:
        return await self._in_pool(self.verify, password, password_hash)

    @property
    def pending(self) -> int:
        """Hashes running or queued on the pool now."""
        with self._lock:
            return self._pending

    async def _in_pool(self, work: Callable[..., Hashed], *args: object) -> Hashed:
        """``work(*args)`` on the pool; its slot is freed when the hash ends, even if the caller stopped waiting."""
        self._take_slot()
        try:
            future = self._pool.submit(work, *args)
        except BaseException:
            self._free_slot()
            raise
        future.add_done_callback(self._free_slot)
        return await asyncio.wrap_future(future)

    def _take_slot(self) -> None:
        with self._lock:
            if self._pending >= self.max_pending:
                raise PasswordHashingBusy(f"{self._pending} password hashes are pending (password_hash_max_pending)")
            self._pending += 1

    def _free_slot(self, _finished: Future[object] | None = None) -> None:
        with self._lock:
            self._pending -= 1

    def close(self) -> None:
        """Drop queued hashes and wait for the running ones (at most ``workers``, each well under a second)."""
        self._pool.shutdown(wait=True, cancel_futures=True)


def make_passwords(settings: ServerSettings) -> Passwords:
    hasher = PasswordHash(
        (
            Argon2Hasher(
                time_cost=settings.argon2_time_cost,
                memory_cost=settings.argon2_memory_kib,
                parallelism=settings.argon2_parallelism,
            ),
        )
    )
    return Passwords(
        hasher,
        hasher.hash(secrets.token_urlsafe(16)),
        workers=settings.password_hash_workers,
        max_pending=settings.password_hash_max_pending,
    )


def revoke_user_tokens(session: Session, user_id: int) -> int:
    """Revoke every live token of ``user_id`` in the caller's transaction; how many."""
    statement = update(Token).where(Token.user_id == user_id, Token.revoked_at.is_(None))
    return session.execute(statement.values(revoked_at=utc_now())).rowcount


def new_token() -> str:
    return secrets.token_urlsafe(TOKEN_BYTES)


def token_digest(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def one_time_password() -> str:
    return "".join(secrets.choice(PASSWORD_ALPHABET) for _ in range(ONE_TIME_PASSWORD_LENGTH))
