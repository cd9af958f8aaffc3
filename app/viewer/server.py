"""Serving the viewer: a viser server (its bundled client, no network needed) with the session on it.

`ViewerApp` is usable alone (`softgrasp view`, with a solve pool of its own: one worker, no queue, the
limits of `ViewerConfig.solve_limits`) or started and stopped from another server's lifespan (the console
passes its own solve pool, so the viewer's Run is queued and limited like a run of the console). A Run's
worker writes its result into `ViewerConfig.results_dir` (by default a temporary folder, removed at stop).
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path

import viser

from app.resources import examples_root
from app.results import Result
from app.scenario import AnyScenario, load_scenario
from app.solve_pool import SolveFunction, SolveLimits, SolvePool
from app.viewer.commands import LoadPlan, Run, ShowResult
from app.viewer.library import ScenarioLibrary
from app.viewer.session import ViewerSession

log = logging.getLogger(__name__)

DEFAULT_EXAMPLE = "resist_convex"


def default_saved_dir() -> Path:
    """$XDG_DATA_HOME/softgrasp/scenarios (default ~/.local/share/softgrasp/scenarios)."""
    base = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    return base / "softgrasp" / "scenarios"


@dataclass(frozen=True)
class ViewerConfig:
    """Where to listen and which scenarios to offer. `port=0` lets the OS choose (see ViewerApp.port).
    `solve_limits` bound each Run when the viewer has a solve pool of its own; `results_dir` is where each
    Run's result is written (None: a temporary folder of the viewer's, removed when it stops)."""

    host: str = "127.0.0.1"
    port: int = 8080
    scenario: Path | None = None
    examples_dir: Path = field(default_factory=examples_root)
    saved_dir: Path = field(default_factory=default_saved_dir)
    run_on_start: bool = False
    solve_limits: SolveLimits = field(default_factory=SolveLimits)
    results_dir: Path | None = None
    plan: Path | None = None


class ViewerApp:
    """A running viewer: the viser server, its session and writer thread. Validates `config.scenario`
    first (ScenarioError before anything listens). Use as a context manager or call stop().

    `config.plan`, a written plan, is opened once the viewer is up (`app.plan_view`). Run calls `solve` (default `app.solve.solve_result`; it must be importable by name) in a worker
    process of `pool`, or of a pool of its own that stop() closes."""

    def __init__(self, config: ViewerConfig, solve: SolveFunction | None = None, pool: SolvePool | None = None) -> None:
        if config.scenario is not None:
            load_scenario(config.scenario)
        extra = (config.scenario,) if config.scenario is not None else ()
        library = ScenarioLibrary(config.examples_dir, config.saved_dir, extra)
        self.server = viser.ViserServer(host=config.host, port=config.port, label="softgrasp viewer", verbose=False)
        self.server.gui.configure_theme(show_share_button=False, control_width="large", show_logo=False)
        self.server.gui.main_panel.dock_right()  # the canvas is the rest of the window: camera.initial_view frames it
        self.server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.server.scene.configure_environment_map(None)
        self.server.scene.add_light_hemisphere("/lights/fill", sky_color=(255, 255, 255), ground_color=(150, 150, 150), intensity=0.8)
        self._own_pool = pool is None
        if pool is None:
            pool = SolvePool(workers=1, queue_size=0, limits=config.solve_limits)
            pool.start()
        self._own_results = config.results_dir is None
        results_dir = Path(tempfile.mkdtemp(prefix="softgrasp-viewer-")) if config.results_dir is None else config.results_dir
        results_dir.mkdir(parents=True, exist_ok=True)
        self.session = ViewerSession(self.server, library, pool, results_dir, solve)
        labels = list(library.entries())
        preferred = f"example: {DEFAULT_EXAMPLE}"
        initial = (
            f"file: {config.scenario}"
            if config.scenario is not None
            else preferred
            if preferred in labels
            else labels[0]
            if labels
            else None
        )
        self.session.start(initial)
        if config.plan is not None:
            self.session.submit(LoadPlan(config.plan))
        if config.run_on_start and initial is not None:
            self.session.submit(Run())
        self._stopped = threading.Event()
        log.info("viewer listening on %s", self.url)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.port}/"

    def show_result(self, scenario: AnyScenario, result: Result | Path, label: str) -> None:
        """Load `scenario` (as `label`) and show its stored `result` on every tab: a result document's path
        (read frame by frame, its store beside it) or a typed result."""
        self.session.submit(ShowResult(scenario, result, label))

    def serve_forever(self) -> None:
        """Block until stop() is called (from another thread) or Ctrl-C."""
        try:
            self._stopped.wait()
        except KeyboardInterrupt:
            log.info("viewer interrupted")
        finally:
            self.stop()

    def stop(self) -> None:
        if self._stopped.is_set():
            return
        self._stopped.set()
        self.session.stop()
        self.server.stop()
        if self._own_pool:
            self.session.pool.close()
        if self._own_results:
            shutil.rmtree(self.session.results_dir, ignore_errors=True)

    def __enter__(self) -> "ViewerApp":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
