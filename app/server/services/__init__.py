"""The console's services: ``Services``, everything the routes share (built once per application and
owned by its lifespan), and in the modules of this package the console's rules, one module per
resource. A rule refuses with a typed ``Refusal`` (``app.server.services.refusals``) carrying a
reason code, never an HTTP status: the routes map requests to these functions and refusals to
responses (``app.server.routes.common``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from app.results import Result
from app.scenario import AnyScenario
from app.server.db import Database
from app.server.principals import TokenCache
from app.server.ratelimit import LoginLimits
from app.server.rig import Rig
from app.server.run_results import RunResults
from app.server.security import Passwords
from app.server.settings import ServerSettings
from app.server.stop_lane import StopLane
from app.server.workers.execution import ExecutionManager
from app.server.workers.progress import ProgressBoard
from app.server.workers.solver import RunSolver

LOGIN_WINDOW_S = 60.0


class ViewerPort(Protocol):
    """What the console asks of the viewer it started (``app.viewer.server.ViewerApp``)."""

    @property
    def url(self) -> str:
        """Where a browser opens the viewer."""
        ...

    def show_result(self, scenario: AnyScenario, result: Result | Path, label: str) -> None:
        """Show ``result`` of ``scenario`` on every open viewer tab, titled ``label``: a result document's
        path (read frame by frame, its store beside it) or a typed result."""
        ...

    def stop(self) -> None: ...


@dataclass
class Services:
    settings: ServerSettings
    database: Database
    passwords: Passwords
    rig: Rig
    board: ProgressBoard
    solver: RunSolver
    executions: ExecutionManager
    login_limits: LoginLimits
    tokens: TokenCache
    results: RunResults
    viewer: ViewerPort | None = None
    stop_lane: StopLane | None = None

    @property
    def viewer_url(self) -> str | None:
        return None if self.viewer is None else self.viewer.url
