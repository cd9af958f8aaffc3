"""The console's runs on the solve pool (``app.solve_pool``): each run's state in the store, its
audit row when it ends and its live progress on the board.

A run's place in the pool is reserved before its row is written (``QueueFull`` → 429), so a full
queue costs no write. The pool's worker moves the run from queued to solving when it takes it
(a run cancelled meanwhile is skipped) and to solved, failed or cancelled when the solve ends.

The solve's worker process writes the result itself (``app.stored_solve.SolveIntoStore``) as the
file pair of ``RunResults.document(run_id)`` and makes it durable before it reports; the run is
recorded as solved only then, with the summary's path and SHA-256 (never the result in the row). A
run that ends otherwise has its files, if any were left, removed.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from app.server.audit import audit
from app.server.db import Database
from app.server.models import utc_now
from app.server.run_results import RunResults
from app.server.states import RunState
from app.server.store import move_run
from app.server.workers.progress import ProgressBoard
from app.solve_pool import SolveJob, SolveOutcome, SolvePool
from app.stored_solve import SolveIntoStore, StoredOutcome, remove_result_files

UNFINISHED = (RunState.QUEUED, RunState.SOLVING)


class RunSolver:
    """The console's runs, solved on ``pool`` (which the viewer may share), their results written where ``results`` reads them."""

    def __init__(self, database: Database, board: ProgressBoard, pool: SolvePool, results: RunResults) -> None:
        self.database = database
        self.board = board
        self.pool = pool
        self.results = results
        self._lock = threading.Lock()
        self._jobs: dict[int, SolveJob] = {}

    def reserve(self) -> None:
        """Claim a queue place before the run row is written; ``QueueFull`` if there is none."""
        self.pool.reserve()

    def release(self) -> None:
        self.pool.release()

    def submit(self, run_id: int, document: str) -> None:
        """Queue a run whose place was reserved: its scenario document is parsed and solved in the worker."""
        solve = SolveIntoStore(self.results.document(run_id))
        with self._lock:
            self._jobs[run_id] = self.pool.submit(document, _RunListener(self, run_id), label=f"run-{run_id}", solve=solve, reserved=True)
        self.board.publish("run", run_id, state=RunState.QUEUED, phase=None, fraction=0.0)

    def cancel(self, run_id: int) -> bool:
        """Cancel a queued or running solve; False if the pool does not hold it."""
        with self._lock:
            job = self._jobs.get(run_id)
        if job is None:
            return False
        job.cancel()
        return True

    def worker_pid(self, run_id: int) -> int | None:
        with self._lock:
            job = self._jobs.get(run_id)
        return None if job is None else job.pid

    def _started(self, run_id: int) -> bool:
        with self.database.write_sessions.begin() as session:
            started = move_run(session, run_id, (RunState.QUEUED,), RunState.SOLVING, started_at=utc_now())
        if started:
            self.board.publish("run", run_id, state=RunState.SOLVING, phase=None, fraction=0.0)
        else:
            self._forget(run_id)
        return started

    def _finished(self, run_id: int, outcome: SolveOutcome) -> None:
        state, values = self._recorded(run_id, outcome)
        try:
            with self.database.write_sessions.begin() as session:
                # A run fails or is cancelled from either state (a worker that never started it), solves only from solving.
                sources = (RunState.SOLVING,) if state is RunState.SOLVED else UNFINISHED
                moved = move_run(session, run_id, sources, state, **values)
                if moved:
                    audit(
                        session,
                        f"run.{state}",
                        actor=None,
                        actor_name="solver",
                        target_type="run",
                        target_id=run_id,
                        outcome="ok" if state is RunState.SOLVED else "failed",
                        error=values["error"],
                    )
            if not moved or state is not RunState.SOLVED:
                remove_result_files(self.results.document(run_id))
        finally:
            self._forget(run_id)
        self.board.publish("run", run_id, state=state, error=values["error"], fraction=1.0 if state is RunState.SOLVED else None)

    def _recorded(self, run_id: int, outcome: SolveOutcome) -> tuple[RunState, dict[str, Any]]:
        """The state a finished solve moves its run to and the values recorded with it."""
        values: dict[str, Any] = {"error": outcome.error, "finished_at": utc_now()}
        if outcome.state != RunState.SOLVED:
            return RunState(outcome.state), values
        try:
            stored = StoredOutcome.model_validate_json(outcome.result_json or "")
        except ValidationError as error:
            return RunState.FAILED, {**values, "error": f"the solve worker's report does not parse: {error}"}
        document = Path(stored.document)
        if document != self.results.document(run_id).resolve():
            return RunState.FAILED, {**values, "error": f"the solve worker wrote the result at {document}, not where run {run_id}'s goes"}
        values.update(result_path=self.results.relative(document), result_sha256=stored.sha256, progress_fraction=1.0)
        return RunState.SOLVED, values

    def _forget(self, run_id: int) -> None:
        with self._lock:
            self._jobs.pop(run_id, None)


class _RunListener:
    """One run's side of its solve job."""

    def __init__(self, solver: RunSolver, run_id: int) -> None:
        self.solver = solver
        self.run_id = run_id

    def started(self) -> bool:
        return self.solver._started(self.run_id)

    def progress(self, phase: str, fraction: float) -> None:
        self.solver.board.publish("run", self.run_id, state=RunState.SOLVING, phase=phase, fraction=fraction)

    def finished(self, outcome: SolveOutcome) -> None:
        self.solver._finished(self.run_id, outcome)
