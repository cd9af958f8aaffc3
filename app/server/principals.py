"""Who a bearer token authenticates: an immutable snapshot of the user, and a short-lived cache of it.

Every authenticated request needs the token's user. Looking it up costs a database read per
request; the cache answers repeated requests from memory for at most
``ttl_s`` seconds. This process drops entries itself the moment it revokes a token or changes a
user (logout, password change, role or disabled flag), so here a revocation takes effect at once;
another process sharing a server database sees it within ``ttl_s``.

When an entry expires, every client using that token misses at the same moment. Concurrent
misses for one token share a single lookup: without that, each of them took its own thread-pool
hop and the burst of 50 lookups every ``ttl_s`` was the p99 of the console under load.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from datetime import datetime, timezone


@dataclass(frozen=True)
class Principal:
    """The authenticated user as the routes see it (never an ORM instance shared between requests)."""

    id: int
    username: str
    role: str
    disabled: bool
    must_change_password: bool
    created_at: datetime


@dataclass(frozen=True)
class _Entry:
    principal: Principal
    token_expires_at: datetime
    cached_until_monotonic_s: float


class TokenCache:
    """Token SHA-256 → Principal, each entry kept ``ttl_s`` seconds at most (0 disables the cache)."""

    def __init__(self, ttl_s: float, max_entries: int = 4096) -> None:
        self.ttl_s = ttl_s
        self.max_entries = max_entries
        self._entries: OrderedDict[str, _Entry] = OrderedDict()
        self._lookups: dict[str, asyncio.Task[Principal | None]] = {}
        self._generation = 0  # bumped by every forget: a lookup begun before one must not fill the cache
        self._lock = threading.Lock()

    async def resolve(self, token_sha256: str, lookup: Callable[[], Awaitable[tuple[Principal, datetime] | None]]) -> Principal | None:
        """The token's principal from the cache, else from ``lookup`` (principal and token expiry, or None).

        Concurrent misses for one token await the same lookup; a caller that is cancelled does not
        cancel it for the others.
        """
        cached = self.get(token_sha256)
        if cached is not None:
            return cached
        with self._lock:
            task = self._lookups.get(token_sha256)
            if task is None:
                task = asyncio.ensure_future(self._look_up(token_sha256, lookup, self._generation))
                self._lookups[token_sha256] = task
        return await asyncio.shield(task)

    async def _look_up(
        self, token_sha256: str, lookup: Callable[[], Awaitable[tuple[Principal, datetime] | None]], generation: int
    ) -> Principal | None:
        try:
            found = await lookup()
        finally:
            with self._lock:
                if self._lookups.get(token_sha256) is asyncio.current_task():
                    del self._lookups[token_sha256]
        if found is None:
            return None
        principal, token_expires_at = found
        with self._lock:
            if generation == self._generation:
                self._store(token_sha256, principal, token_expires_at)
        return principal

    def get(self, token_sha256: str) -> Principal | None:
        """The cached principal, or None if absent, older than ``ttl_s`` or past the token's expiry."""
        with self._lock:
            entry = self._entries.get(token_sha256)
            if entry is None:
                return None
            if entry.cached_until_monotonic_s <= time.monotonic() or entry.token_expires_at <= datetime.now(timezone.utc):
                del self._entries[token_sha256]
                return None
            return entry.principal

    def _store(self, token_sha256: str, principal: Principal, token_expires_at: datetime) -> None:
        if self.ttl_s <= 0:
            return
        self._entries[token_sha256] = _Entry(principal, token_expires_at, time.monotonic() + self.ttl_s)
        self._entries.move_to_end(token_sha256)
        while len(self._entries) > self.max_entries:
            self._entries.popitem(last=False)

    def forget_token(self, token_sha256: str) -> None:
        with self._lock:
            self._forget_lookups()
            self._entries.pop(token_sha256, None)

    def forget_user(self, user_id: int) -> None:
        with self._lock:
            self._forget_lookups()
            for digest in [d for d, entry in self._entries.items() if entry.principal.id == user_id]:
                del self._entries[digest]

    def _forget_lookups(self) -> None:
        """Requests arriving after a forget start their own lookup instead of joining one begun before it."""
        self._generation += 1
        self._lookups.clear()
