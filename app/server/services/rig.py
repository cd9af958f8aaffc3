"""The rig: its state and its procedures, each run under the execution manager so that STOP aborts
it like an execution, each operator-confirmed and audited (refusals too).

- The hand's initialisation: HSG first (the strain stop), HI (once per power-up; the fingers
  move), then the finger to its home counts; executions are refused until it has run.
- The retract: the plan from where the devices are now (read, read-only), with its hash; run only
  if the devices, re-read, still give the hash reviewed (after an aborted or failed execution:
  release the finger, return home).
"""

from __future__ import annotations

from collections.abc import Callable

from app.server.audit import audit
from app.server.principals import Principal
from app.server.rig import Rig, reading_public
from app.server.schemas import HandStatePublic, ProcedurePublic, RetractPublic, RigPublic
from app.server.services import Services
from app.server.services.refusals import Reason, Refusal, conflict
from app.server.workers.execution import Procedure, ProcedureKind, RigBusy
from hardware.dryrun import RigReading
from hardware.errors import HardwareError, TrajectoryValidationError
from hardware.executor import Executor
from hardware.plan import RetractPlan


def hand_public(rig: Rig) -> HandStatePublic:
    record = rig.hand.record
    return HandStatePublic(
        initialized=record.initialized,
        initialized_at=record.initialized_at,
        initialized_by=record.initialized_by,
        cleared_at=record.cleared_at,
        cleared_reason=record.cleared_reason,
        durable=rig.hand.path is not None,
    )


def procedure_public(procedure: Procedure) -> ProcedurePublic:
    return ProcedurePublic(
        id=procedure.id,
        kind=procedure.kind,
        state=procedure.state,
        detail=procedure.detail,
        plan_sha256=procedure.plan_sha256,
        started_by=procedure.started_by,
        started_at=procedure.started_at,
        finished_at=procedure.finished_at,
    )


def rig_state(services: Services) -> RigPublic:
    rig = services.rig
    last = services.executions.last_procedure
    return RigPublic(
        name=rig.name,
        backend=services.settings.backend,
        purpose=rig.purpose,
        identity=rig.identity,
        hand=hand_public(rig),
        stop_engaged=rig.gate.reason is not None,
        busy=services.executions.busy_reason(),
        last_procedure=procedure_public(last) if last else None,
    )


def procedure(services: Services, procedure_id: int) -> ProcedurePublic:
    found = services.executions.procedure(procedure_id)
    if found is None:
        raise Refusal(Reason.NOT_FOUND, f"procedure {procedure_id} not found (only recent ones are kept)")
    return procedure_public(found)


def _refused(services: Services, user: Principal, client: str, action: str, refusal: Refusal) -> Refusal:
    """Audit ``refusal`` of ``action`` in a transaction of its own; return it to raise."""
    with services.database.write_sessions.begin() as session:
        audit(session, action, actor=user, outcome="refused", client=client, refusal=refusal.reason, reason=refusal.message)
    return refusal


def _start(
    services: Services,
    user: Principal,
    client: str,
    action: str,
    kind: ProcedureKind,
    work: Callable[[Executor], str],
    plan_sha256: str | None = None,
    **detail: object,
) -> ProcedurePublic:
    """Start the procedure (``CONFLICT`` while the rig is held or latched), audit who started it."""
    try:
        started = services.executions.start_procedure(kind, user.username, work, plan_sha256)
    except RigBusy as busy:
        raise _refused(services, user, client, action, conflict(str(busy))) from None
    with services.database.write_sessions.begin() as session:
        audit(session, action, actor=user, target_type="procedure", target_id=started.id, client=client, plan_sha256=plan_sha256, **detail)
    return procedure_public(started)


def initialize_hand(services: Services, user: Principal, client: str) -> ProcedurePublic:
    """The hand's initialisation as a procedure; the record is cleared first, so a failed or stopped
    initialisation leaves the hand "not initialised"."""
    rig = services.rig

    def work(executor: Executor) -> str:
        if rig.hand.initialized:
            rig.hand.clear(f"re-initialisation by {user.username}")
        counts = executor.initialize_hand()
        rig.hand.mark_initialized(user.username)
        return f"hand initialised (HI, HSG {rig.calibration.limits.hsg}) by {user.username}; the finger is at {counts} counts"

    return _start(services, user, client, "rig.hand.initialize", "hand.initialize", work, was_initialized=rig.hand.initialized)


def _read_retract(services: Services, speed_scale: float) -> tuple[RigReading, RetractPlan]:
    """Read the devices (read-only) and compile the retract from where they are; ``CONFLICT`` if either fails."""
    rig = services.rig
    try:
        with services.executions.reading("reading the rig for a retract") as recorder:
            reading = rig.read(recorder)
    except RigBusy as busy:
        raise conflict(f"no retract now: {busy}") from None
    except (HardwareError, OSError) as error:
        raise conflict(f"the rig could not be read: {type(error).__name__}: {error}") from None
    try:
        return reading, rig.retract_plan(reading, speed_scale)
    except TrajectoryValidationError as error:
        raise conflict(
            f"no safe retract from {reading_public(reading).pose_mm} mm: {error}; bring the arm home with the teach pendant"
        ) from None


def review_retract(services: Services, speed_scale: float) -> RetractPublic:
    """What a retract would move now: the finger released to its home counts, the arm home from where it stopped."""
    reading, plan = _read_retract(services, speed_scale)
    return services.rig.retract_public(plan, reading)


def run_retract(services: Services, plan_sha256: str, speed_scale: float, user: Principal, client: str) -> ProcedurePublic:
    """Re-read the devices, recompile the retract and run it only if its hash is ``plan_sha256``, the one reviewed."""
    action = "rig.retract"
    try:
        reading, plan = _read_retract(services, speed_scale)
    except Refusal as refusal:
        raise _refused(services, user, client, action, refusal) from None
    rig = services.rig
    problem = None
    if plan.sha256 != plan_sha256:
        problem = (
            f"plan_sha256: the retract from where the devices are now hashes to {plan.sha256}, not the reviewed "
            f"{plan_sha256} (they moved since): review it again"
        )
    elif not plan.steps:
        problem = "nothing to retract: the arm is home and the finger at its home counts"
    elif any(step.barrett for step in plan.steps) and not rig.hand.initialized:
        problem = "the hand is not initialised since its power-up; initialise it first (POST /api/v1/rig/hand/initialize)"
    if problem is not None:
        raise _refused(services, user, client, action, conflict(problem))

    def work(executor: Executor) -> str:
        report = executor.run(plan)
        x, y, z = report.final_pose.as_tuple()[:3]
        return f"retracted: the arm at ({x:.1f}, {y:.1f}, {z:.1f}) mm, the finger at {report.final_counts} counts"

    return _start(
        services,
        user,
        client,
        action,
        "retract",
        work,
        plan.sha256,
        speed_scale=speed_scale,
        from_mm=reading_public(reading).pose_mm,
        from_counts=reading.finger_counts,
    )
