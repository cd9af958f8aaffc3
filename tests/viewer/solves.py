"""Solve functions for the viewer's tests. Run solves in a worker process of the solve pool, so each is a
picklable module-level class; what a test must see of the solve goes through files."""

from __future__ import annotations

import pickle
import time
from dataclasses import dataclass
from pathlib import Path

from app.results import Result, parse_result
from app.solve import solve_result


@dataclass(frozen=True)
class CannedSolve:
    """Returns the result of `document` after reporting progress, like solve_result."""

    result: Result

    @classmethod
    def of(cls, document: dict) -> CannedSolve:
        return cls(parse_result(document))

    def __call__(self, scenario, progress=None) -> Result:  # type: ignore[no-untyped-def]
        if progress is not None:
            progress("squeeze", 0.5)
        return self.result


@dataclass(frozen=True)
class SlowSolve:
    """Creates `started`, then reports progress every 10 ms for `duration_s` and fails: only a cancel or the
    time limit ends it early."""

    started: Path
    duration_s: float = 10.0

    def __call__(self, scenario, progress=None) -> Result:  # type: ignore[no-untyped-def]
        self.started.touch()
        steps = round(self.duration_s / 0.01)
        for k in range(steps):
            progress("squeeze", k / steps)
            time.sleep(0.01)
        raise AssertionError("the solve should have been stopped")


@dataclass(frozen=True)
class GatedSolve:
    """The real solver, whose first progress call creates `in_solver` and waits (at most 10 s) for `release`."""

    in_solver: Path
    release: Path

    def __call__(self, scenario, progress=None) -> Result:  # type: ignore[no-untyped-def]
        def gated(phase: str, fraction: float) -> None:
            self.in_solver.touch()
            deadline = time.monotonic() + 10.0
            while not self.release.exists() and time.monotonic() < deadline:
                time.sleep(0.01)
            progress(phase, fraction)

        return solve_result(scenario, gated)


@dataclass(frozen=True)
class RecordingSolve:
    """The real solver; each solve leaves (scenario, result document) pickled in `directory` (`solved()` reads them)."""

    directory: Path

    def __call__(self, scenario, progress=None) -> Result:  # type: ignore[no-untyped-def]
        result = solve_result(scenario, progress)
        number = len(list(self.directory.glob("solve-*.pickle")))
        (self.directory / f"solve-{number:03d}.pickle").write_bytes(pickle.dumps((scenario, result.model_dump(mode="json"))))
        return result

    def solved(self) -> list[tuple]:
        return [pickle.loads(path.read_bytes()) for path in sorted(self.directory.glob("solve-*.pickle"))]
