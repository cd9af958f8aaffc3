"""Everything the routes share, built once per application and owned by its lifespan."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from app.server.db import Database
from app.server.principals import TokenCache
from app.server.ratelimit import LoginLimits
from app.server.rig import Rig
from app.server.security import Passwords
from app.server.settings import ServerSettings
from app.server.stop_lane import StopLane
from app.server.workers.execution import ExecutionManager
from app.server.workers.progress import ProgressBoard
from app.server.workers.solver import SolverPool

LOGIN_WINDOW_S = 60.0


@dataclass
class Services:
    settings: ServerSettings
    database: Database
    passwords: Passwords
    rig: Rig
    board: ProgressBoard
    solver: SolverPool
    executions: ExecutionManager
    login_limits: LoginLimits
    tokens: TokenCache
    viewer: Any = None
    viewer_url: str | None = None
    stop_lane: StopLane | None = None
    urls: list[str] = field(default_factory=list)
