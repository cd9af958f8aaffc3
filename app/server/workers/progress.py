"""In-memory live progress of runs and executions, read by the server-sent-event streams."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

from app.server.states import EXECUTION_TRANSITIONS, RUN_TRANSITIONS

# The states nothing follows (a rig procedure ends in one of the execution's: succeeded, aborted, failed).
TERMINAL = frozenset(state for table in (RUN_TRANSITIONS, EXECUTION_TRANSITIONS) for state, after in table.items() if not after)


@dataclass
class ProgressEntry:
    version: int = 0
    state: dict[str, Any] = field(default_factory=dict)
    updated_monotonic_s: float = field(default_factory=time.monotonic)


class ProgressBoard:
    """Latest state per (kind, id) with a version counter; readers poll for a newer version."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._entries: dict[tuple[str, int], ProgressEntry] = {}

    def publish(self, kind: str, item_id: int, **state: Any) -> None:
        with self._lock:
            entry = self._entries.setdefault((kind, item_id), ProgressEntry())
            entry.state = {**entry.state, **state}
            entry.version += 1
            entry.updated_monotonic_s = time.monotonic()

    def read(self, kind: str, item_id: int) -> tuple[int, dict[str, Any]] | None:
        with self._lock:
            entry = self._entries.get((kind, item_id))
            return None if entry is None else (entry.version, dict(entry.state))

    @staticmethod
    def is_terminal(state: dict[str, Any]) -> bool:
        return state.get("state") in TERMINAL
