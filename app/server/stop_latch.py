"""The rig's stop latch: a STOP engages it, an operator clears it with a reason.

While engaged, the rig's ``MotionGate`` refuses every device write but a stop, and the console
refuses new executions (409 naming the stop). The state lives in one small file next to the store,
one 4 KiB block rewritten in place and ``fdatasync``'ed (0.2–0.5 ms here, against 1.6–5 ms for a
temporary file, rename and two fsyncs), with a SHA-256 of the record inside it: a write torn by a
crash does not verify, and an unverifiable latch starts the server latched (fail closed). So a
latch survives a crash or restart, and its write never waits behind the database's write queue.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import threading
from dataclasses import asdict, dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

from hardware.gate import MotionGate

log = logging.getLogger(__name__)

BLOCK_BYTES = 4096


@dataclass(frozen=True)
class StopRecord:
    """The latch's state. ``stop_id`` counts stops over the rig's life (0: never stopped)."""

    engaged: bool = False
    stop_id: int = 0
    stopped_at: str | None = None
    stopped_from: str | None = None
    cleared_at: str | None = None
    cleared_by: str | None = None
    clear_reason: str | None = None

    def describe(self) -> str:
        return f"STOP #{self.stop_id} at {self.stopped_at} from {self.stopped_from}"


class StopLatch:
    def __init__(self, path: Path, gate: MotionGate) -> None:
        self.path = path
        self.gate = gate
        self._lock = threading.Lock()  # the record and the gate; never held across disk I/O
        self._write_lock = threading.Lock()  # one writer of the file at a time, always the latest record
        self._record = self._load()
        self._fd: int | None = None
        if self._record.engaged:
            gate.latch(self.refusal())
            log.warning("the rig is latched by %s (from before this start); clear it with POST /api/v1/stop/clear", self._record.describe())

    @property
    def record(self) -> StopRecord:
        return self._record

    def refusal(self) -> str:
        return f"the rig is stopped by {self._record.describe()}; an operator must clear it (POST /api/v1/stop/clear)"

    def engage(self, client: str) -> StopRecord:
        """Latch the gate now (no device write but a stop begins after this returns); persist later."""
        with self._lock:
            self._record = StopRecord(True, self._record.stop_id + 1, _now(), client)
            self.gate.latch(self.refusal())
            return self._record

    def persist(self) -> bool:
        """Write the latest state durably; False (logged) when the disk refused."""
        with self._write_lock:
            try:
                self._write(self._record)
            except OSError:
                log.exception("the stop latch could not be written to %s", self.path)
                return False
        return True

    def clear(self, username: str, reason: str) -> StopRecord | None:
        """Persist the cleared state, then release the gate; None if another STOP came meanwhile.

        The caller has checked that nothing is still stopping. ``OSError`` (nothing released) when
        the disk refuses: a clear that would not survive a restart is not made."""
        with self._write_lock:
            stop_id = self._record.stop_id
            cleared = replace(self._record, engaged=False, cleared_at=_now(), cleared_by=username, clear_reason=reason)
            self._write(cleared)
            with self._lock:
                if self._record.stop_id != stop_id:
                    return None  # its own persist, waiting for the write lock, writes it latched again
                self._record = cleared
                self.gate.release()
                return cleared

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def _write(self, record: StopRecord) -> None:
        """The record's block, in place; the file and its folder entry are made durable once, at creation."""
        if self._fd is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            created = not self.path.exists()
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
            if created:
                os.pwrite(self._fd, _block(record), 0)
                os.fsync(self._fd)
                _fsync_folder(self.path.parent)
                return
        os.pwrite(self._fd, _block(record), 0)
        os.fdatasync(self._fd)

    def _load(self) -> StopRecord:
        try:
            stored = json.loads(self.path.read_bytes().decode("utf-8").strip())
            text = json.dumps(stored["record"], sort_keys=True)
            if hashlib.sha256(text.encode()).hexdigest() != stored["sha256"]:
                raise ValueError("checksum mismatch (a torn or altered write)")
            return StopRecord(**stored["record"])
        except FileNotFoundError:
            return StopRecord()
        except (OSError, ValueError, TypeError, KeyError) as error:
            # An unreadable latch fails closed: latched, until an operator clears it.
            log.error("the stop latch %s is unreadable (%s): starting latched", self.path, error)
            return StopRecord(True, 0, _now(), f"unreadable latch file {self.path.name}")


def _block(record: StopRecord) -> bytes:
    text = json.dumps(asdict(record), sort_keys=True)
    stored = {"record": asdict(record), "sha256": hashlib.sha256(text.encode()).hexdigest()}
    data = json.dumps(stored, ensure_ascii=False).encode("utf-8")  # a 500-character reason fits in UTF-8
    if len(data) >= BLOCK_BYTES:
        raise ValueError(f"stop record of {len(data)} bytes does not fit the latch's {BLOCK_BYTES}-byte block")
    return data.ljust(BLOCK_BYTES - 1) + b"\n"


def _now() -> str:
    return datetime.now(timezone.utc).isoformat()


def _fsync_folder(folder: Path) -> None:
    directory = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)
