"""Solving into the result store: the solve pool's worker writes the result's files and reports where they are.

A solve's result crosses the solve pool's pipe as the JSON of what the solve function returns. Inline,
a 20k-node pickup's result is some 650 MB of JSON, and even its summary is 71 MB that the receiver
would parse again. `SolveIntoStore(document)` is a solve function for `app.solve_pool` that solves,
writes the result with `app.store.write_result` at `document` (the summary, and the store beside it),
makes both files durable (fsync of the files and their folder, so that a result recorded as solved
survives a crash of the machine) and returns a `StoredOutcome`: the summary's path, size and SHA-256.
The pool sends that back as its JSON (`SolveOutcome.result_json`, a few hundred bytes), which
`StoredOutcome.model_validate_json` reads. The console's runs and the viewer's Run solve this way.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from app.scenario import AnyScenario
from app.solve_pool import SolveFunction
from app.store import file_sha256, store_path, write_result


class StoredOutcome(BaseModel):
    """Where a solve left its result: the summary's `document` (absolute path), its size (bytes) and SHA-256,
    whether a store was written beside it (not for fixed contacts), the analysis, status and frame count."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    document: str
    size: int = Field(ge=0)
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    has_store: bool
    analysis: str
    status: str
    frames: int = Field(ge=0)


@dataclass(frozen=True)
class SolveIntoStore:
    """Solve with `solve` (default `app.solve.solve_result`), then write the result at `document` and its
    store beside it; a picklable solve function of the pool (its `solve`, if given, must be picklable too)."""

    document: Path
    solve: SolveFunction | None = None

    def __call__(self, scenario: AnyScenario, progress: Callable[[str, float], None] | None = None) -> StoredOutcome:
        from app.solve import solve_result

        result = (self.solve or solve_result)(scenario, progress=progress)
        self.document.parent.mkdir(parents=True, exist_ok=True)
        written = write_result(result, self.document)
        for path in (written.store, written.document):
            if path is not None:
                make_durable(path)
        make_durable(self.document.parent)
        return StoredOutcome(
            document=str(self.document.resolve()),
            size=self.document.stat().st_size,
            sha256=file_sha256(self.document),
            has_store=written.store is not None,
            analysis=result.analysis,
            status=result.status,
            frames=len(getattr(result, "frames", ())),
        )


def make_durable(path: Path) -> None:
    """fsync a written file or a folder (its entries: the renames that put the files in place)."""
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def remove_result_files(document: Path) -> None:
    """Remove a result's summary, its store and the partial files a killed writer may have left."""
    store = store_path(document)
    for path in (document, store, document.with_name(f".{document.name}.partial"), store.with_name(f".{store.name}.partial")):
        path.unlink(missing_ok=True)
