"""Commands from GUI callbacks, the solve worker and tests to the session's single writer thread.

`client` is the browser tab that caused the command (None from Python), where refusals are shown.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.lazy_result import LazyResult
from app.results import Result


@dataclass(frozen=True)
class SelectFrame:
    index: int


@dataclass(frozen=True)
class ShowEvent:
    """Show the frame of event `index` (its # in the events table); refused on `client`'s tab if there is none."""

    index: int
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class LoadPlan:
    """Open the plan written at `path` (`softgrasp plan -o`): its base scenario, its candidates, its quality map."""

    path: Path
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class LoadCandidate:
    """Load candidate `rank` (0 best) of the open plan as the scenario, and run it."""

    rank: int
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class SetCamera:
    """Turn every tab's camera to `preset` (`app.viewer.camera.PRESETS`) at the shown frame."""

    preset: str
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class ExportView:
    """Send `client` a PNG of its current view (rendered by its browser, `height` × `width` pixels)."""

    client: viser.ClientHandle
    height: int = 1080
    width: int = 1440


@dataclass(frozen=True)
class ExportPlots:
    """Send `client` the plotted series (per frame: phase, parameter, each finger's force and work) as CSV."""

    client: viser.ClientHandle


@dataclass(frozen=True)
class StepEvent:
    """Jump to the next (+1) or previous (-1) event or phase boundary."""

    step: int


@dataclass(frozen=True)
class TogglePlay:
    pass


@dataclass(frozen=True)
class SetView:
    """Display options changed (force scale, outline, playback speed): re-read them from the GUI."""


@dataclass(frozen=True)
class PickOnSurface:
    """A click on the object: a world-frame ray (origin in metres, direction) from the browser's camera."""

    origin_m: np.ndarray
    direction: np.ndarray
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class DragPlacement:
    """A placement gizmo of `finger` moved to `position_m` (3,); applied when `phase` is "end"."""

    finger: str
    position_m: np.ndarray
    phase: str
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class EditScenario:
    """Replace the scenario field at `path` (e.g. ("material",) or ("fingers", "F1", "node")) with `value`
    (None removes it); refused with a notification if the result is not a valid scenario."""

    path: tuple[str, ...]
    value: Any
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class LoadScenario:
    """Load the library entry labelled `label`."""

    label: str
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class SaveScenario:
    name: str
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class Run:
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class Cancel:
    client: viser.ClientHandle | None = None


@dataclass(frozen=True)
class RunProgress:
    job: int
    phase: str
    fraction: float


@dataclass(frozen=True)
class RunFinished:
    """The worker's outcome: exactly one of `document` (the result's summary the worker wrote, beside its
    store), `error` (message) or `cancelled`."""

    job: int
    document: Path | None = None
    error: str | None = None
    cancelled: bool = False


@dataclass(frozen=True)
class ShowResult:
    """Load `scenario` (as `label`) and replace the timeline with its stored `result`, e.g. of a run
    the operator console solved: a result document's path (read frame by frame), a typed result held in
    memory, or a result already open (`app.lazy_result.LazyResult`, which the session then owns and closes)."""

    scenario: Any
    result: Result | Path | LazyResult
    label: str


@dataclass(frozen=True)
class Barrier:
    """Set `done` once every earlier command has been handled."""

    done: threading.Event = field(default_factory=threading.Event)


@dataclass(frozen=True)
class Stop:
    pass


Command = (
    SelectFrame
    | ShowEvent
    | LoadPlan
    | LoadCandidate
    | SetCamera
    | ExportView
    | ExportPlots
    | StepEvent
    | TogglePlay
    | SetView
    | PickOnSurface
    | DragPlacement
    | EditScenario
    | LoadScenario
    | SaveScenario
    | Run
    | Cancel
    | RunProgress
    | RunFinished
    | ShowResult
    | Barrier
    | Stop
)
