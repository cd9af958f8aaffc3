"""POST /stop: every authenticated user, never rate-limited; aborts all executions at once."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Request

from app.server.audit import audit
from app.server.deps import AnyAuthenticatedUser, ServicesDep, client_address
from app.server.schemas import ErrorPublic, StopPublic
from hardware.errors import HardwareError

log = logging.getLogger(__name__)

router = APIRouter(tags=["stop"], responses={401: {"model": ErrorPublic}})


@router.post("/stop", response_model=StopPublic)
def stop(user: AnyAuthenticatedUser, request: Request, services: ServicesDep) -> StopPublic:
    """Stop first, write the audit row after: the database never delays a stop."""
    stopped = services.executions.stop_all()
    devices_stopped, problem = True, None
    if not stopped:
        try:
            services.executions.stop_idle_devices()
        except (HardwareError, OSError) as error:
            devices_stopped, problem = False, f"{type(error).__name__}: {error}"
            log.error("stop with no execution running: devices not reachable: %s", problem)
    with services.database.write_sessions.begin() as session:
        audit(session, "stop", actor=user, outcome="ok" if devices_stopped else "failed", client=client_address(request),
              executions=stopped, device_error=problem)
    return StopPublic(stopped_execution_ids=stopped, devices_stopped=devices_stopped)
