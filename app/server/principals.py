"""Who a bearer token authenticates: an immutable snapshot of the user, and a short-lived cache of it.

Every authenticated request needs the token's user. Looking it up costs a database read and a
thread-pool hop per request; the cache answers repeated requests from memory for at most
``ttl_s`` seconds. This process drops entries itself the moment it revokes a token or changes a
user (logout, password change, role or disabled flag), so here a revocation takes effect at once;
another process sharing a server database sees it within ``ttl_s``.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from datetime import datetime, timezone

from app.server.models import User


@dataclass(frozen=True)
class Principal:
    """The authenticated user as the routes see it (never an ORM instance shared between requests)."""

    id: int
    username: str
    role: str
    disabled: bool
    must_change_password: bool
    created_at: datetime

    @classmethod
    def of(cls, user: User) -> Principal:
        return cls(id=user.id, username=user.username, role=user.role, disabled=user.disabled,
                   must_change_password=user.must_change_password, created_at=user.created_at)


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
        self._lock = threading.Lock()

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

    def put(self, token_sha256: str, principal: Principal, token_expires_at: datetime) -> None:
        if self.ttl_s <= 0:
            return
        with self._lock:
            self._entries[token_sha256] = _Entry(principal, token_expires_at, time.monotonic() + self.ttl_s)
            self._entries.move_to_end(token_sha256)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)

    def forget_token(self, token_sha256: str) -> None:
        with self._lock:
            self._entries.pop(token_sha256, None)

    def forget_user(self, user_id: int) -> None:
        with self._lock:
            for digest in [d for d, entry in self._entries.items() if entry.principal.id == user_id]:
                del self._entries[digest]
