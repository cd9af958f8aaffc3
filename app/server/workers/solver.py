"""Solves in worker processes: a bounded queue (``QueueFull`` → 429), a time limit, cancel, and
an address-space limit per process. A worker that dies (killed, out of memory) fails its run;
the server carries on.

Each job gets its own process from a forkserver that has already imported the solver, so a start
costs a fork, not a NumPy/SciPy import, and killing a job never touches another.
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
from typing import Any

from sqlalchemy import update

from app.server.audit import audit
from app.server.db import Database
from app.server.models import RunRow, utc_now
from app.server.workers.progress import ProgressBoard

log = logging.getLogger(__name__)

PROGRESS_MIN_INTERVAL_S = 0.05
POLL_INTERVAL_S = 0.05


class QueueFull(RuntimeError):
    """Every worker is busy and the queue holds ``solver_queue_size`` runs already."""


class JobCancelled(Exception):
    """Raised inside the worker's progress callback to stop the solve."""


def solve_in_worker(connection: Connection, document: str, memory_limit_mb: int) -> None:
    """Worker process entry: parse, solve, send ("progress", phase, fraction)... then one final message."""
    limit_bytes = memory_limit_mb * 1024 * 1024
    resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))
    from app.scenario import ScenarioError, parse_scenario
    from app.solve import solve_scenario

    last_sent = [0.0]

    def progress(phase: str, fraction: float) -> None:
        now = time.monotonic()
        if now - last_sent[0] >= PROGRESS_MIN_INTERVAL_S or fraction >= 1.0:
            last_sent[0] = now
            connection.send(("progress", str(phase), float(fraction)))

    try:
        result = solve_scenario(parse_scenario(document), progress=progress)
        text = json.dumps(result, allow_nan=False)
    except ScenarioError as error:
        connection.send(("error", f"invalid scenario: {error}"))
    except MemoryError:
        connection.send(("error", f"solver ran out of memory (limit {memory_limit_mb} MB)"))
    except ValueError as error:
        connection.send(("error", f"solver failed: {error}"))
    except Exception as error:  # noqa: BLE001 - any solver failure becomes the run's error message
        connection.send(("error", f"solver failed: {type(error).__name__}: {error}"))
    else:
        connection.send(("result", text))
    finally:
        connection.close()


@dataclass
class Job:
    run_id: int
    document: str
    actor_id: int | None
    cancel: threading.Event = field(default_factory=threading.Event)
    process: Any = None


class SolverPool:
    def __init__(
        self, database: Database, board: ProgressBoard, *, workers: int, queue_size: int, time_limit_s: float,
        memory_limit_mb: int, on_finished: Callable[[int, str], None] | None = None,
    ) -> None:
        self.database = database
        self.board = board
        self.workers = workers
        self.queue_size = queue_size
        self.time_limit_s = time_limit_s
        self.memory_limit_mb = memory_limit_mb
        self.on_finished = on_finished
        self._context = multiprocessing.get_context("forkserver")
        self._context.set_forkserver_preload(["app.solve", "app.scenario"])
        self._lock = threading.Condition()
        self._pending: deque[Job] = deque()
        self._running: dict[int, Job] = {}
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
        """Claim a queue place before the run row is written; raise ``QueueFull`` if there is none."""
        with self._lock:
            if self._closed or len(self._pending) + len(self._running) + self._reserved >= self.capacity:
                raise QueueFull(f"solver queue full ({self.workers} worker(s) busy, {self.queue_size} queued)")
            self._reserved += 1

    def release(self) -> None:
        with self._lock:
            self._reserved -= 1

    def submit(self, run_id: int, document: str, actor_id: int | None) -> None:
        """Queue a run whose place was reserved."""
        with self._lock:
            self._reserved -= 1
            self._pending.append(Job(run_id, document, actor_id))
            self._lock.notify()
        self.board.publish("run", run_id, state="queued", phase=None, fraction=0.0)

    def cancel(self, run_id: int) -> bool:
        """Cancel a queued or running job; False if the pool does not hold it."""
        with self._lock:
            for job in self._pending:
                if job.run_id == run_id:
                    job.cancel.set()
                    return True
            job = self._running.get(run_id)
        if job is None:
            return False
        job.cancel.set()
        return True

    def worker_pid(self, run_id: int) -> int | None:
        with self._lock:
            job = self._running.get(run_id)
            return None if job is None or job.process is None else job.process.pid

    def close(self, timeout_s: float = 5.0) -> None:
        with self._lock:
            self._closed = True
            for job in list(self._pending) + list(self._running.values()):
                job.cancel.set()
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
                self._running[job.run_id] = job
            try:
                self._run(job)
            except Exception:  # noqa: BLE001 - a broken job must not stop the worker thread
                log.exception("solver job for run %d failed unexpectedly", job.run_id)
                self._finish(job, "failed", error="internal error in the solver pool (see the server log)")
            finally:
                with self._lock:
                    self._running.pop(job.run_id, None)

    def _run(self, job: Job) -> None:
        if job.cancel.is_set():
            self._finish(job, "cancelled", error="cancelled before it started")
            return
        with self.database.write_sessions.begin() as session:
            started = session.execute(
                update(RunRow).where(RunRow.id == job.run_id, RunRow.state == "queued")
                .values(state="solving", started_at=utc_now())
            ).rowcount
        if started != 1:
            return
        self.board.publish("run", job.run_id, state="solving", phase=None, fraction=0.0)
        receiver, sender = self._context.Pipe(duplex=False)
        process = self._context.Process(
            target=solve_in_worker, args=(sender, job.document, self.memory_limit_mb), name=f"solve-run-{job.run_id}",
            daemon=True,
        )
        process.start()
        sender.close()
        job.process = process
        deadline = time.monotonic() + self.time_limit_s
        outcome: tuple[str, str | None, str | None] | None = None
        try:
            while outcome is None:
                if job.cancel.is_set():
                    outcome = ("cancelled", None, "cancelled by request")
                    break
                if time.monotonic() > deadline:
                    outcome = ("failed", None, f"time limit of {self.time_limit_s:g} s exceeded; the worker was killed")
                    break
                if receiver.poll(POLL_INTERVAL_S):
                    try:
                        message = receiver.recv()
                    except (EOFError, OSError):
                        process.join(timeout=1.0)
                        outcome = ("failed", None, f"worker process died (exit code {process.exitcode})")
                        break
                    if message[0] == "progress":
                        self.board.publish("run", job.run_id, state="solving", phase=message[1], fraction=message[2])
                    elif message[0] == "result":
                        outcome = ("solved", message[1], None)
                    else:
                        outcome = ("failed", None, message[1])
                elif not process.is_alive() and not receiver.poll():
                    outcome = ("failed", None, f"worker process died (exit code {process.exitcode})")
        finally:
            receiver.close()
            if process.is_alive():
                process.kill()
            process.join(timeout=5.0)
        state, result, error = outcome
        self._finish(job, state, result=result, error=error)

    def _finish(self, job: Job, state: str, *, result: str | None = None, error: str | None = None) -> None:
        with self.database.write_sessions.begin() as session:
            changed = session.execute(
                update(RunRow).where(RunRow.id == job.run_id, RunRow.state.in_(("queued", "solving")))
                .values(state=state, result=result, error=error, finished_at=utc_now(),
                        progress_fraction=1.0 if state == "solved" else RunRow.progress_fraction)
            ).rowcount
            if changed:
                audit(session, f"run.{state}", actor=None, actor_name="solver", target_type="run", target_id=job.run_id,
                      outcome="ok" if state == "solved" else "failed", error=error)
        self.board.publish("run", job.run_id, state=state, error=error, fraction=1.0 if state == "solved" else None)
        log.info("run %d %s%s", job.run_id, state, f": {error}" if error else "")
        if self.on_finished is not None:
            self.on_finished(job.run_id, state)
