"""The stop latch as the devices see it: every device write that could make something move passes
through a gate (stops, and queries that cannot move anything, such as a heartbeat, a status or a
position read, do not).

``MotionGate.command(device)`` is held around the write of one command. ``latch(reason)`` takes
the same lock, so once it returns no non-stop write can begin until ``release()``, and a write
that began before it has already reached the link. Stops never go through the gate: stopping is
always allowed, also while latched.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from hardware.errors import StopEngaged


class MotionGate:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._reason: str | None = None

    @contextmanager
    def command(self, device: str) -> Iterator[None]:
        """Hold the gate around writing one command; ``StopEngaged`` (nothing written) while latched."""
        with self._lock:
            if self._reason is not None:
                raise StopEngaged(device, self._reason)
            yield

    def latch(self, reason: str) -> None:
        with self._lock:
            self._reason = reason

    def release(self) -> None:
        with self._lock:
            self._reason = None

    @property
    def reason(self) -> str | None:
        """Why the gate is latched, or None when commands may pass."""
        return self._reason
