"""A solve in a worker thread: reports progress and its outcome as commands; cancellable between
progress calls of the solver."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from app.results import Result
from app.scenario import Scenario, ScenarioError
from app.solve import solve_result
from app.viewer.commands import Command, RunFinished, RunProgress

log = logging.getLogger(__name__)

SolveFunction = Callable[..., Result]


class SolveCancelled(Exception):
    """Raised from the progress callback to stop a solve the user cancelled."""


class SolveJob:
    """Runs `solve(scenario, progress=...)` on a daemon thread; `submit` receives RunProgress (at most every
    `progress_interval_s`) and exactly one RunFinished."""

    def __init__(
        self, job: int, scenario: Scenario, submit: Callable[[Command], None],
        solve: SolveFunction = solve_result, progress_interval_s: float = 0.1,
    ) -> None:
        self.job = job
        self.scenario = scenario
        self._submit = submit
        self._solve = solve
        self._interval_s = progress_interval_s
        self._cancel = threading.Event()
        self._last_report_s = 0.0
        self.thread = threading.Thread(target=self._work, name=f"softgrasp-solve-{job}", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def cancel(self) -> None:
        self._cancel.set()

    def _progress(self, phase: str, fraction: float) -> None:
        if self._cancel.is_set():
            raise SolveCancelled
        now = time.monotonic()
        if now - self._last_report_s >= self._interval_s:
            self._last_report_s = now
            self._submit(RunProgress(self.job, phase, fraction))

    def _work(self) -> None:
        started = time.monotonic()
        try:
            result = self._solve(self.scenario, progress=self._progress)
        except SolveCancelled:
            outcome = RunFinished(self.job, cancelled=True)
        except ScenarioError as error:
            outcome = RunFinished(self.job, error=str(error))
        except Exception as error:
            log.exception("solve %d failed", self.job)
            outcome = RunFinished(self.job, error=f"internal solver error ({type(error).__name__}); details are in the server log")
        else:
            outcome = RunFinished(self.job, result=result)
        log.info("solve %d finished in %.2f s", self.job, time.monotonic() - started)
        self._submit(outcome)
