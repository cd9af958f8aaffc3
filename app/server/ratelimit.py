"""Sliding-window limits (one process, in memory) on failed logins. Never applied to /stop.

A login *reserves* its slots before its password is checked, in one step with the check of the
limit, so concurrent attempts cannot all pass a limit read before any of them was recorded. A
failed attempt keeps its slots (it is the recorded failure); a successful one, or one refused
before hashing, gives them back. Attempts are limited per username (folded, see
``app.server.models.username_key``) and per client address, so neither one user's password nor a
stream of random usernames from one address gets more than its limit of Argon2 checks a minute.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Literal

from app.server.settings import ServerSettings

MAX_KEYS = 10_000


class SlidingWindowLimiter:
    """At most ``limit`` reservations per key within any ``window_s`` seconds.

    At most ``max_keys`` keys are tracked: when that many have reservations inside the window, a
    new key is refused (fails closed) rather than letting the table grow without bound.
    """

    def __init__(self, limit: int, window_s: float, max_keys: int = MAX_KEYS) -> None:
        self.limit = limit
        self.window_s = window_s
        self.max_keys = max_keys
        self._lock = threading.Lock()
        self._stamps: dict[str, deque[float]] = {}

    def reserve(self, key: str) -> float | None:
        """Take one of ``key``'s slots if one is free (atomically): its time stamp, else None."""
        with self._lock:
            now = time.monotonic()
            if key not in self._stamps and not self._room_for_a_key(now):
                return None
            stamps = self._recent(key, now)
            if len(stamps) >= self.limit:
                return None
            stamps.append(now)
            self._stamps[key] = stamps
            return now

    def release(self, key: str, stamp: float) -> None:
        """Give back the slot ``reserve`` returned as ``stamp``."""
        with self._lock:
            stamps = self._stamps.get(key)
            if stamps is None:
                return
            with contextlib.suppress(ValueError):
                stamps.remove(stamp)
            if not stamps:
                del self._stamps[key]

    def retry_after_s(self, key: str) -> float:
        """Seconds until ``key`` has a free slot again (0 if it has one now)."""
        with self._lock:
            now = time.monotonic()
            stamps = self._recent(key, now)
            if len(stamps) < self.limit:
                return 0.0
            return max(0.0, stamps[len(stamps) - self.limit] + self.window_s - now)

    def _recent(self, key: str, now: float) -> deque[float]:
        stamps = self._stamps.get(key, deque())
        while stamps and now - stamps[0] >= self.window_s:
            stamps.popleft()
        return stamps

    def _room_for_a_key(self, now: float) -> bool:
        if len(self._stamps) < self.max_keys:
            return True
        for key in [key for key, stamps in self._stamps.items() if not stamps or now - stamps[-1] >= self.window_s]:
            del self._stamps[key]
        return len(self._stamps) < self.max_keys


@dataclass(frozen=True)
class LoginRefused:
    """Too many failed logins for ``scope``; ``audit`` is True for the first refusal of that key in a window."""

    scope: Literal["username", "address"]
    retry_after_s: int
    audit: bool


class LoginAttempt:
    """The slots one login attempt holds: they stay recorded as a failure unless ``give_back`` returns them."""

    def __init__(self, limits: LoginLimits, username_key: str, username_stamp: float, address: str, address_stamp: float) -> None:
        self._limits = limits
        self._username = (username_key, username_stamp)
        self._address = (address, address_stamp)

    def give_back(self) -> None:
        """The attempt succeeded, or was refused before its password was checked: it does not count."""
        self._limits.by_username.release(*self._username)
        self._limits.by_address.release(*self._address)


class LoginLimits:
    """Failed logins per username and per client address, each a sliding window."""

    def __init__(self, per_username: int, per_address: int, window_s: float) -> None:
        self.by_username = SlidingWindowLimiter(per_username, window_s)
        self.by_address = SlidingWindowLimiter(per_address, window_s)
        # One audit row per limited key and window: a flood of refusals must not become a flood of writes.
        self._audited_refusals = SlidingWindowLimiter(1, window_s)

    @classmethod
    def for_settings(cls, settings: ServerSettings, window_s: float) -> LoginLimits:
        return cls(settings.login_attempts_per_minute, settings.login_attempts_per_address_per_minute, window_s)

    def reserve(self, username_key: str, address: str) -> LoginAttempt | LoginRefused:
        """Reserve the attempt's slots for both keys, or refuse it holding neither."""
        address_stamp = self.by_address.reserve(address)
        if address_stamp is None:
            return self._refused("address", self.by_address, address)
        username_stamp = self.by_username.reserve(username_key)
        if username_stamp is None:
            self.by_address.release(address, address_stamp)
            return self._refused("username", self.by_username, username_key)
        return LoginAttempt(self, username_key, username_stamp, address, address_stamp)

    def first_refusal_in_window(self, key: str) -> bool:
        """True once per ``key`` and window: whether this refusal should write its audit row."""
        return self._audited_refusals.reserve(key) is not None

    def _refused(self, scope: Literal["username", "address"], limiter: SlidingWindowLimiter, key: str) -> LoginRefused:
        retry_after_s = max(1, math.ceil(limiter.retry_after_s(key)))
        return LoginRefused(scope, retry_after_s, audit=self.first_refusal_in_window(f"{scope}\0{key}"))
