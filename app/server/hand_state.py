"""Whether the Barrett Hand was initialised (HI) since its power-up, when and by whom.

The hand needs HI once per power-up, and HI moves the fingers: it runs only on an operator's
explicit request (POST /api/v1/rig/hand/initialize), and executions are refused until it has.
On the real backend the record is durable (an atomic replace of a small JSON file, fsynced with
its directory), since the hand stays powered across server restarts; on the simulated backend
it lives in memory, as the simulated hand "powers up" with the server. The record is cleared
when the hand answers ERR 4 (motor not initialised) to any command: it was power-cycled since.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

from hardware.errors import BarrettHandError, ExecutionAborted

log = logging.getLogger(__name__)

# Barrett status/error bit: "motor not initialised" (hardware.md §1.1, manual §5.1.3).
ERR_NOT_INITIALIZED = 4


@dataclass(frozen=True)
class HandRecord:
    initialized: bool
    initialized_at: datetime | None = None
    initialized_by: str | None = None
    cleared_at: datetime | None = None
    cleared_reason: str | None = None


def not_initialized_cause(error: BaseException) -> BarrettHandError | None:
    """The hand's ERR 4 behind ``error`` (itself, or an aborted execution's cause), if any."""
    cause: object = error.cause if isinstance(error, ExecutionAborted) else error
    seen = 0
    while isinstance(cause, BaseException) and not isinstance(cause, BarrettHandError) and seen < 8:
        cause, seen = cause.__cause__, seen + 1
    if isinstance(cause, BarrettHandError) and cause.code & ERR_NOT_INITIALIZED:
        return cause
    return None


class HandState:
    """``HandState(path)`` is durable at ``path``; ``HandState(None)`` lives in memory."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._record = self._load()

    @property
    def record(self) -> HandRecord:
        return self._record

    @property
    def initialized(self) -> bool:
        return self._record.initialized

    def mark_initialized(self, by: str) -> HandRecord:
        return self._set(HandRecord(True, datetime.now(timezone.utc), by))

    def clear(self, reason: str) -> HandRecord:
        log.warning("hand initialisation record cleared: %s", reason)
        return self._set(HandRecord(False, cleared_at=datetime.now(timezone.utc), cleared_reason=reason))

    def note_error(self, error: BaseException) -> bool:
        """Clear the record if ``error`` is (or was caused by) the hand's ERR 4; True if it was."""
        hand_error = not_initialized_cause(error)
        if hand_error is None:
            return False
        self.clear(f"the hand answered ERR {hand_error.code} to {hand_error.command!r}: not initialised (power-cycled?)")
        return True

    def _set(self, record: HandRecord) -> HandRecord:
        with self._lock:
            if self.path is not None:
                self._write(record)
            self._record = record
        return record

    def _load(self) -> HandRecord:
        """A missing or unreadable file reads as "not initialised" (fail closed: HI is asked for)."""
        if self.path is None or not self.path.exists():
            return HandRecord(False)
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            return HandRecord(
                initialized=data["initialized"] is True,
                initialized_at=_time(data.get("initialized_at")),
                initialized_by=data.get("initialized_by"),
                cleared_at=_time(data.get("cleared_at")),
                cleared_reason=data.get("cleared_reason"),
            )
        except (OSError, ValueError, KeyError, TypeError) as error:
            log.error("hand state %s unreadable (%s): the hand counts as not initialised", self.path, error)
            return HandRecord(False, cleared_reason=f"the hand state file was unreadable: {error}")

    def _write(self, record: HandRecord) -> None:
        assert self.path is not None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        temporary = self.path.with_suffix(self.path.suffix + ".tmp")
        document = {key: (value.isoformat() if isinstance(value, datetime) else value) for key, value in asdict(record).items()}
        with open(temporary, "w", encoding="utf-8") as handle:
            json.dump(document, handle, sort_keys=True)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, self.path)
        directory = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(directory)
        finally:
            os.close(directory)


def _time(value: object) -> datetime | None:
    return datetime.fromisoformat(value) if isinstance(value, str) else None
