"""Solves in worker processes: the one runner of the console's runs and the viewer's Run.

A bounded queue (``QueueFull`` when every worker is busy and the queue holds ``queue_size`` jobs), a
wall-clock time limit and an address-space limit per solve, cancel at any time, and a worker that
dies (killed, out of memory) fails only its own job.

Each job gets its own process from a forkserver that has already imported the solver, so a start
costs a fork, not a NumPy/SciPy import, and killing a job (cancel, time limit) never touches
another. The scenario and the solve function are pickled into that process: a solve function must
be importable by name (a module-level function, or an instance of a module-level class).
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import resource
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any, Literal, Protocol

from pydantic import BaseModel

from app.scenario import AnyScenario

log = logging.getLogger(__name__)

PROGRESS_MIN_INTERVAL_S = 0.05
POLL_INTERVAL_S = 0.05
KILL_JOIN_TIMEOUT_S = 5.0
DEFAULT_TIME_LIMIT_S = 300.0
DEFAULT_MEMORY_LIMIT_MB = 2048

SolveFunction = Callable[..., BaseModel]
"""``solve(scenario, progress=...)`` returning the typed result, or a pydantic model standing for it (the
console's ``StoredOutcome``: where the worker wrote the result); ``progress(phase, fraction)``.
``None`` in a job means ``app.solve.solve_result``, imported in the worker only."""

OutcomeState = Literal["solved", "failed", "cancelled"]


class QueueFull(RuntimeError):
    """Every worker is busy and the queue holds ``queue_size`` jobs already."""


@dataclass(frozen=True)
class SolveLimits:
    """What one solve may use: ``time_limit_s`` wall-clock seconds from its worker's start (then the
    worker is killed), ``memory_limit_mb`` MiB of address space (``RLIMIT_AS`` of the worker)."""

    time_limit_s: float = DEFAULT_TIME_LIMIT_S
    memory_limit_mb: int = DEFAULT_MEMORY_LIMIT_MB


@dataclass(frozen=True)
class SolveOutcome:
    """How a job ended: ``solved`` with the result document's JSON text, or ``failed`` / ``cancelled``
    with the reason in operator words."""

    state: OutcomeState
    result_json: str | None = None
    error: str | None = None


class SolveListener(Protocol):
    """What a job's submitter hears, on the pool's worker thread."""

    def started(self) -> bool:
        """The job leaves the queue for a worker; False drops it (nothing runs, ``finished`` is not called)."""
        ...

    def progress(self, phase: str, fraction: float) -> None:
        """At most every ``PROGRESS_MIN_INTERVAL_S`` while the solve runs; ``fraction`` in [0, 1]."""
        ...

    def finished(self, outcome: SolveOutcome) -> None:
        """Exactly once per job that was not dropped."""
        ...


def solve_in_worker(connection: Connection, scenario: AnyScenario | str, solve: SolveFunction | None, memory_limit_mb: int) -> None:
    """Worker process entry: limit the address space, parse (a document's JSON text) and solve, send
    ``("progress", phase, fraction)``... then one final ``("result", json)`` or ``("error", message)``."""
    limit_bytes = memory_limit_mb * 1024 * 1024
    resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))
    from app.scenario import ScenarioError, parse_scenario
    from app.solve import solve_result

    last_sent = [0.0]

    def progress(phase: str, fraction: float) -> None:
        now = time.monotonic()
        if now - last_sent[0] >= PROGRESS_MIN_INTERVAL_S or fraction >= 1.0:
            last_sent[0] = now
            connection.send(("progress", str(phase), float(fraction)))

    try:
        parsed = parse_scenario(scenario) if isinstance(scenario, str) else scenario
        result = (solve or solve_result)(parsed, progress=progress)
        text = json.dumps(result.model_dump(mode="json"), allow_nan=False)
    except ScenarioError as error:
        connection.send(("error", f"invalid scenario: {error}"))
    except MemoryError:
        connection.send(("error", f"solver ran out of memory (limit {memory_limit_mb} MB)"))
    except ValueError as error:
        connection.send(("error", f"solver failed: {error}"))
    except Exception as error:  # noqa: BLE001 - any solver failure becomes the job's error message
        connection.send(("error", f"solver failed: {type(error).__name__}: {error}"))
    else:
        connection.send(("result", text))
    finally:
        connection.close()


@dataclass(eq=False)
class SolveJob:
    """One queued or running solve; ``cancel()`` from any thread stops it (killing its worker)."""

    label: str
    scenario: AnyScenario | str
    solve: SolveFunction | None
    listener: SolveListener
    _cancel: threading.Event = field(default_factory=threading.Event)
    _process: Any = None

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    @property
    def pid(self) -> int | None:
        """The worker process's id while it runs (None while queued)."""
        process = self._process
        return None if process is None else process.pid


class SolvePool:
    """``workers`` threads, each running one job at a time in a process of its own, under ``limits``."""

    def __init__(self, *, workers: int, queue_size: int, limits: SolveLimits) -> None:
        self.workers = workers
        self.queue_size = queue_size
        self.limits = limits
        self._context = multiprocessing.get_context("forkserver")
        self._context.set_forkserver_preload(["app.solve", "app.scenario"])
        self._lock = threading.Condition()
        self._pending: deque[SolveJob] = deque()
        self._running: set[SolveJob] = set()
        self._reserved = 0
        self._closed = False
        self._threads: list[threading.Thread] = []

    @property
    def capacity(self) -> int:
        return self.workers + self.queue_size

    def start(self) -> None:
        for index in range(self.workers):
            thread = threading.Thread(target=self._work, name=f"solver-{index}", daemon=True)
            thread.start()
            self._threads.append(thread)

    def reserve(self) -> None:
        """Claim a place for a later ``submit(..., reserved=True)``; ``QueueFull`` if there is none."""
        with self._lock:
            self._claim()
            self._reserved += 1

    def release(self) -> None:
        """Give back a place reserved and never submitted."""
        with self._lock:
            self._reserved -= 1

    def _claim(self) -> None:
        if self._closed or len(self._pending) + len(self._running) + self._reserved >= self.capacity:
            raise QueueFull(f"solver queue full ({self.workers} worker(s) busy, {self.queue_size} queued)")

    def submit(
        self,
        scenario: AnyScenario | str,
        listener: SolveListener,
        *,
        label: str,
        solve: SolveFunction | None = None,
        reserved: bool = False,
    ) -> SolveJob:
        """Queue a solve of ``scenario`` (a model, or a document's JSON text parsed in the worker);
        ``QueueFull`` unless a place is free or was ``reserved``."""
        job = SolveJob(label, scenario, solve, listener)
        with self._lock:
            if reserved:
                self._reserved -= 1
            else:
                self._claim()
            self._pending.append(job)
            self._lock.notify()
        return job

    def close(self, timeout_s: float = 5.0) -> None:
        """Cancel every job and wait (at most ``timeout_s`` per worker thread) for the workers to end."""
        with self._lock:
            self._closed = True
            for job in (*self._pending, *self._running):
                job.cancel()
            self._lock.notify_all()
        for thread in self._threads:
            thread.join(timeout=timeout_s)

    def _work(self) -> None:
        while True:
            with self._lock:
                while not self._pending and not self._closed:
                    self._lock.wait()
                if self._closed and not self._pending:
                    return
                job = self._pending.popleft()
                self._running.add(job)
            try:
                self._run(job)
            except Exception:  # noqa: BLE001 - a broken job must not stop the worker thread
                log.exception("solve %s failed unexpectedly", job.label)
                job.listener.finished(SolveOutcome("failed", error="internal error in the solver pool (see the server log)"))
            finally:
                with self._lock:
                    self._running.discard(job)

    def _run(self, job: SolveJob) -> None:
        if job.cancelled:
            job.listener.finished(SolveOutcome("cancelled", error="cancelled before it started"))
            return
        if not job.listener.started():
            return
        receiver, sender = self._context.Pipe(duplex=False)
        process = self._context.Process(
            target=solve_in_worker,
            args=(sender, job.scenario, job.solve, self.limits.memory_limit_mb),
            name=f"solve-{job.label}",
            daemon=True,
        )
        process.start()
        sender.close()
        job._process = process
        try:
            outcome = self._watch(job, process, receiver)
        finally:
            receiver.close()
            if process.is_alive():
                process.kill()
            process.join(timeout=KILL_JOIN_TIMEOUT_S)
        log.info("solve %s %s%s", job.label, outcome.state, f": {outcome.error}" if outcome.error else "")
        job.listener.finished(outcome)

    def _watch(self, job: SolveJob, process: Any, receiver: Connection) -> SolveOutcome:
        """Relay progress until the worker answers, dies, is cancelled or runs out of time."""
        deadline = time.monotonic() + self.limits.time_limit_s
        while True:
            if job.cancelled:
                return SolveOutcome("cancelled", error="cancelled by request")
            if time.monotonic() > deadline:
                return SolveOutcome("failed", error=f"time limit of {self.limits.time_limit_s:g} s exceeded; the worker was killed")
            if receiver.poll(POLL_INTERVAL_S):
                try:
                    message = receiver.recv()
                except (EOFError, OSError):
                    process.join(timeout=1.0)
                    return SolveOutcome("failed", error=f"worker process died (exit code {process.exitcode})")
                if message[0] == "progress":
                    job.listener.progress(message[1], message[2])
                elif message[0] == "result":
                    return SolveOutcome("solved", result_json=message[1])
                else:
                    return SolveOutcome("failed", error=message[1])
            elif not process.is_alive() and not receiver.poll():
                return SolveOutcome("failed", error=f"worker process died (exit code {process.exitcode})")
