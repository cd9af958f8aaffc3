"""STOP's audit row and the latch's clearing.

STOP itself (``ExecutionManager.emergency_stop``) never waits on the store: its audit row is
written after the answer (``record_stop``), naming the token's user when a valid one came with it.
An operator clears the latch with a reason once every stopped execution has ended.
"""

from __future__ import annotations

import logging

from sqlalchemy.orm import Session

from app.server.audit import audit
from app.server.principals import Principal
from app.server.services import Services
from app.server.services.refusals import conflict
from app.server.stop_latch import StopRecord
from app.server.workers.execution import StopOutcome

log = logging.getLogger(__name__)


def record_stop(services: Services, outcome: StopOutcome, client: str, user: Principal | None) -> None:
    """The audit row of a STOP: who stopped (``None``: anonymous), from where, and what stopped."""
    with services.database.write_sessions.begin() as session:
        audit(
            session,
            "stop",
            actor=user,
            actor_name=None if user else "anonymous",
            outcome="ok" if outcome.devices_stopped else "failed",
            client=client,
            stop_id=outcome.record.stop_id,
            executions=outcome.stopped_execution_ids,
            device_error=outcome.device_error,
            latch_durable=outcome.latch_durable,
        )


def clear(services: Services, session: Session, reason: str, user: Principal, client: str) -> StopRecord:
    """Clear the stop latch; refused (audited) unless it is engaged and every stopped execution has ended."""
    latch = services.executions.latch
    refusal = None
    if not latch.record.engaged:
        refusal = "the rig is not stopped"
    elif active := services.executions.active_ids():
        refusal = f"execution(s) {active} are still stopping; clear once they have ended"
    with session.begin():
        record = latch.clear(user.username, reason) if refusal is None else None
        if record is None and refusal is None:
            refusal = f"a new stop ({latch.record.describe()}) arrived while clearing"
        if record is not None:
            audit(session, "stop.clear", actor=user, client=client, stop_id=record.stop_id, reason=reason)
        else:
            audit(session, "stop.clear", actor=user, outcome="refused", client=client, reason=refusal)
    if record is None:
        raise conflict(refusal or "the stop latch was not cleared")
    log.warning("stop latch %d cleared by %s: %s", record.stop_id, user.username, reason)
    return record
