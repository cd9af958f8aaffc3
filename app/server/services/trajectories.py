"""Trajectories derived from a solved run: canonical form and hash, the rig's validation report, the
device plan at a chosen speed scale (recompiled from the stored result, never the client's copy)
and its dry run."""

from __future__ import annotations

import logging

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.results import ResultError
from app.server.audit import audit
from app.server.models import RunRow, TrajectoryRow
from app.server.principals import Principal
from app.server.schemas import DryRunPublic, PlanPublic, TrajectoryCreate, TrajectoryPublic, ValidationReport
from app.server.services import Services
from app.server.services.refusals import conflict, found
from app.server.states import RunState
from app.server.workers.execution import RigBusy
from hardware.errors import HardwareError, TrajectoryFormatError, TrajectoryValidationError
from hardware.plan import ExecutionPlan
from hardware.trajectory import Trajectory

log = logging.getLogger(__name__)


def trajectory_public(row: TrajectoryRow) -> TrajectoryPublic:
    return TrajectoryPublic(
        id=row.id,
        run_id=row.run_id,
        mode=row.mode,
        speed_m_s=row.speed_m_s,
        accel_m_s2=row.accel_m_s2,
        sha256=row.sha256,
        rig=row.rig,
        valid=row.valid,
        report=ValidationReport.model_validate_json(row.report),
        created_at=row.created_at,
    )


def rebuild(services: Services, run: RunRow, row: TrajectoryRow) -> Trajectory:
    """The trajectory recomputed from the stored result (the executor runs this, not the client's copy)."""
    paths = services.results.open(run).fingertip_paths()
    return Trajectory.from_paths(paths, mode=row.mode, speed_m_s=row.speed_m_s, accel_m_s2=row.accel_m_s2)  # type: ignore[arg-type]


def current_plan(
    services: Services,
    run: RunRow | None,
    row: TrajectoryRow,
    speed_scale: float = 1.0,
) -> tuple[ExecutionPlan, None] | tuple[None, str]:
    """The device plan of a stored trajectory on the configured rig now at ``speed_scale``, or why there is none."""
    if run is None or not run.has_result:
        return None, f"the run of trajectory {row.id} no longer exists"
    if not row.valid or row.rig != services.rig.name:
        return None, f"trajectory {row.id} is not valid for the configured rig '{services.rig.name}'"
    try:
        trajectory = rebuild(services, run, row)
    except (ResultError, TrajectoryFormatError) as error:
        return None, f"trajectory {row.id} cannot be rebuilt from run {run.id}: {error}"
    if trajectory.sha256() != row.sha256:
        return None, f"trajectory {row.id} rebuilt from its run hashes to {trajectory.sha256()}, not {row.sha256}"
    try:
        return services.rig.plan(trajectory, speed_scale), None
    except TrajectoryValidationError as error:
        return None, f"trajectory {row.id} fails validation on the rig now: {error}"


def plan_of(services: Services, session: Session, trajectory_id: int, speed_scale: float) -> tuple[TrajectoryRow, ExecutionPlan]:
    """The stored trajectory and its plan now at ``speed_scale``; ``CONFLICT`` saying why there is none."""
    row = found(session, TrajectoryRow, trajectory_id, "trajectory")
    plan, problem = current_plan(services, session.get(RunRow, row.run_id), row, speed_scale)
    if plan is None:
        raise conflict(problem)
    return row, plan


def review_plan(services: Services, session: Session, trajectory_id: int, speed_scale: float) -> PlanPublic:
    """Everything that will move if the trajectory is approved and executed at ``speed_scale``."""
    return services.rig.plan_public(plan_of(services, session, trajectory_id, speed_scale)[1])


def dry_run(services: Services, session: Session, trajectory_id: int, speed_scale: float) -> DryRunPublic:
    """Read the rig (read-only, holding it) and run the plan against emulators started in that state."""
    _, plan = plan_of(services, session, trajectory_id, speed_scale)
    rig = services.rig
    try:
        with services.executions.reading(f"dry run of trajectory {trajectory_id}") as recorder:
            reading = rig.read(recorder, home_pose=plan.home_pose)
        return rig.dry_run_public(plan, reading, rig.dry_run(plan, reading))
    except RigBusy as busy:
        raise conflict(f"no dry run now: {busy}") from None
    except (HardwareError, OSError) as error:
        log.warning("dry run of trajectory %d: the rig could not be read: %s", trajectory_id, error)
        raise conflict(f"the rig could not be read: {type(error).__name__}: {error}") from None


def derive(services: Services, session: Session, run_id: int, body: TrajectoryCreate, user: Principal, client: str) -> TrajectoryPublic:
    """The trajectory of a solved run (the stored one if the same was derived for this rig before), validated on the rig."""
    with services.database.read_sessions() as read:
        run = found(read, RunRow, run_id, "run")
    if run.state is not RunState.SOLVED or not run.has_result:
        raise conflict(f"run {run_id} is {run.state}; trajectories come from solved runs")
    try:
        paths = services.results.open(run).fingertip_paths()
        trajectory = Trajectory.from_paths(paths, mode=body.mode, speed_m_s=body.speed_m_s, accel_m_s2=body.accel_m_s2)
    except (ResultError, TrajectoryFormatError) as error:
        raise conflict(f"result of run {run_id} gives no trajectory: {error}") from None
    report = services.rig.validate(trajectory)
    sha256 = trajectory.sha256()
    with session.begin():
        existing = session.scalars(select(TrajectoryRow).where(TrajectoryRow.run_id == run_id, TrajectoryRow.sha256 == sha256)).first()
        if existing is not None and existing.rig == report.rig:
            return trajectory_public(existing)
        row = TrajectoryRow(
            run_id=run_id,
            mode=body.mode,
            speed_m_s=body.speed_m_s,
            accel_m_s2=body.accel_m_s2,
            sha256=sha256,
            canonical_json=trajectory.to_canonical_json(),
            rig=report.rig,
            valid=report.valid,
            report=report.model_dump_json(),
            created_by=user.id,
        )
        session.add(row)
        session.flush()
        audit(
            session,
            "trajectory.derive",
            actor=user,
            target_type="trajectory",
            target_id=row.id,
            client=client,
            run_id=run_id,
            sha256=sha256,
            valid=report.valid,
            violations=len(report.violations),
        )
    return trajectory_public(row)


def trajectories_of(session: Session, run_id: int) -> list[TrajectoryPublic]:
    found(session, RunRow, run_id, "run")
    rows = session.scalars(select(TrajectoryRow).where(TrajectoryRow.run_id == run_id).order_by(TrajectoryRow.id)).all()
    return [trajectory_public(r) for r in rows]
