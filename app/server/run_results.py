"""Solved runs' results, read frame by frame and kept open for the next request.

A run solved since migration 0006 keeps its result as a file pair in the data directory:
``results/run-<id>.json``, the version-2 summary, and ``run-<id>.h5`` beside it, its store
(``app.store``, written by the solve worker: ``app.stored_solve``); its row names the summary and holds
its SHA-256, and the summary holds its store's. A run solved before keeps its version-1 document in the
row. ``RunResults.open(run)`` opens either as an ``app.lazy_result.LazyResult``: for the file pair, the
summary is checked against the row's SHA-256 and the store against the summary's (both read once, 0.4 s
for a 20k-node result of 1,200 frames), then the result is kept open, at most ``capacity`` of them, the
least recently used dropped first. Each call checks that both files are still those it opened (inode,
size, modification time: two ``stat`` calls); a file replaced since is opened and checked again. A result
dropped from the cache is closed when the last request reading it lets it go.

A result that cannot be read (a file missing or damaged after a crash, a document that no longer
parses) raises ``ResultError`` (``StoreError`` for the store) naming the file and what is wrong with it.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from app.lazy_result import LazyResult, open_result
from app.results import ResultError, parse_result
from app.server.models import RunRow
from app.store import file_sha256, store_path

DEFAULT_CAPACITY = 4


@dataclass(frozen=True)
class FileState:
    """What says a file is still the one opened: its inode, size and modification time (ns); None if absent."""

    inode: int
    size: int
    modified_ns: int

    @classmethod
    def of(cls, path: Path) -> FileState | None:
        try:
            status = os.stat(path)
        except FileNotFoundError:
            return None
        return cls(status.st_ino, status.st_size, status.st_mtime_ns)


@dataclass(frozen=True)
class Opened:
    sha256: str
    files: tuple[FileState | None, FileState | None]
    result: LazyResult


class RunResults:
    """The results of solved runs, in ``results_dir`` of ``data_dir`` (see the module docstring); thread-safe."""

    def __init__(self, data_dir: Path, results_dir: Path, capacity: int = DEFAULT_CAPACITY) -> None:
        self.data_dir = data_dir
        self.results_dir = results_dir
        self.capacity = capacity
        self._lock = threading.Lock()
        self._opened: OrderedDict[int, Opened] = OrderedDict()
        self._opening: dict[int, threading.Lock] = {}

    def document(self, run_id: int) -> Path:
        """Where run ``run_id``'s summary is written (its store beside it, ``app.store.store_path``)."""
        return self.results_dir / f"run-{run_id}.json"

    def relative(self, document: Path) -> str:
        """``document`` as a row names it: relative to the data directory."""
        return document.resolve().relative_to(self.data_dir.resolve()).as_posix()

    def summary_path(self, run: RunRow) -> Path | None:
        """The file of run's summary, None for a run whose result is in its row."""
        return None if run.result_path is None else self.data_dir / run.result_path

    def open(self, run: RunRow) -> LazyResult:
        """Run's result, read frame by frame (``ResultError`` if it has none or it cannot be read)."""
        document = self.summary_path(run)
        if document is None:
            if run.result is None:
                raise ResultError(f"run {run.id} has no result")
            try:
                return LazyResult.of(parse_result(run.result))
            except ResultError as error:
                raise ResultError(f"run {run.id}'s result no longer parses: {error}") from None
        with self._lock:
            opening = self._opening.setdefault(run.id, threading.Lock())
        with opening:
            files = (FileState.of(document), FileState.of(store_path(document)))
            with self._lock:
                cached = self._opened.get(run.id)
                if cached is not None and cached.sha256 == run.result_sha256 and cached.files == files:
                    self._opened.move_to_end(run.id)
                    return cached.result
                self._opened.pop(run.id, None)
            result = self._read(run, document)
            with self._lock:
                self._opened[run.id] = Opened(run.result_sha256 or "", files, result)
                while len(self._opened) > self.capacity:
                    self._opened.popitem(last=False)
        return result

    def _read(self, run: RunRow, document: Path) -> LazyResult:
        if not document.is_file():
            raise ResultError(f"{document}: no such file; run {run.id}'s result summary was there")
        if file_sha256(document) != run.result_sha256:
            raise ResultError(f"{document}: its SHA-256 is not the one run {run.id} recorded: the file was changed or damaged")
        return open_result(document)

    def forget(self, run_id: int) -> None:
        """Drop run's result from the cache (before its files are removed)."""
        with self._lock:
            self._opened.pop(run_id, None)

    def close(self) -> None:
        with self._lock:
            opened, self._opened = list(self._opened.values()), OrderedDict()
        for entry in opened:
            entry.result.close()
