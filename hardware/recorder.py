"""Append-only record of every byte exchange and execution event, with timestamps."""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

log = logging.getLogger(__name__)

Direction = Literal["tx", "tx_failed", "rx", "event"]


@dataclass(frozen=True)
class ExchangeRecord:
    """One frame sent (``tx``, recorded once written), one whose write failed (``tx_failed``: it may
    not have reached the device, or only in part), one received (``rx``) or an executor event.

    ``time_unix_s`` is wall-clock time for the audit trail; ``time_monotonic_s`` orders records
    across threads and devices.
    """

    time_unix_s: float
    time_monotonic_s: float
    device: str
    direction: Direction
    data: bytes

    def to_json(self) -> str:
        return json.dumps(
            {
                "time_unix_s": round(self.time_unix_s, 6),
                "time_monotonic_s": round(self.time_monotonic_s, 6),
                "device": self.device,
                "direction": self.direction,
                "hex": self.data.hex(),
                "text": self.data.decode("latin-1"),
            },
            sort_keys=True,
        )


class Recorder:
    """Thread-safe, append-only list of ``ExchangeRecord``; optionally mirrored to a JSONL file.

    The file is opened in append mode and flushed after every record, so an audit log survives a
    crash of the process.
    """

    def __init__(self, path: Path | None = None) -> None:
        self._lock = threading.Lock()
        self._records: list[ExchangeRecord] = []
        self._path = path
        self._file = open(path, "a", encoding="utf-8") if path is not None else None

    def record(self, device: str, direction: Direction, data: bytes) -> ExchangeRecord:
        entry = ExchangeRecord(time.time(), time.monotonic(), device, direction, bytes(data))
        with self._lock:
            self._records.append(entry)
            if self._file is not None:
                self._file.write(entry.to_json() + "\n")
                self._file.flush()
        return entry

    def event(self, device: str, text: str) -> ExchangeRecord:
        return self.record(device, "event", text.encode("utf-8"))

    def records(self, device: str | None = None, direction: Direction | None = None) -> tuple[ExchangeRecord, ...]:
        with self._lock:
            selected = tuple(self._records)
        return tuple(r for r in selected if (device is None or r.device == device) and (direction is None or r.direction == direction))

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
