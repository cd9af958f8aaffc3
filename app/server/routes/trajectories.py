"""Trajectories derived from a solved run: canonical form, SHA-256, the rig validation report, the
device plan at a chosen speed scale and its dry run (the rig read, the exact frames the plan sends)."""

from __future__ import annotations

import json
import logging
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, status
from sqlalchemy import select

from app.results import ResultError, parse_result
from app.server.audit import audit
from app.server.deps import (
    Operator,
    Planner,
    ReadSession,
    ServicesDep,
    Viewer,
    WriteSession,
    client_address,
)
from app.server.models import RunRow, TrajectoryRow
from app.server.routes.common import PathId, get_or_404
from app.server.schemas import (
    MIN_SPEED_SCALE,
    DryRunPublic,
    ErrorPublic,
    PlanPublic,
    TrajectoryCreate,
    TrajectoryPublic,
    ValidationReport,
)
from app.server.services import Services
from app.server.workers.execution import RigBusy
from hardware.errors import (
    HardwareError,
    TrajectoryFormatError,
    TrajectoryValidationError,
)
from hardware.plan import ExecutionPlan
from hardware.trajectory import Trajectory

log = logging.getLogger(__name__)

SpeedScaleQuery = Annotated[float, Query(ge=MIN_SPEED_SCALE, le=1.0,
                                         description="fraction of full speed the plan runs at, 0.01 <= s <= 1")]

router = APIRouter(tags=["trajectories"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})


def trajectory_public(row: TrajectoryRow) -> TrajectoryPublic:
    return TrajectoryPublic(
        id=row.id, run_id=row.run_id, mode=row.mode, speed_m_s=row.speed_m_s, accel_m_s2=row.accel_m_s2, sha256=row.sha256,
        rig=row.rig, valid=row.valid, report=ValidationReport.model_validate_json(row.report), created_at=row.created_at,
    )


def rebuild(run: RunRow, row: TrajectoryRow) -> Trajectory:
    """The trajectory recomputed from the stored result (the executor runs this, not the client's copy)."""
    assert run.result is not None
    paths = parse_result(run.result).fingertip_paths()
    return Trajectory.from_paths(paths, mode=row.mode, speed_m_s=row.speed_m_s, accel_m_s2=row.accel_m_s2)  # type: ignore[arg-type]


def current_plan(services: Services, run: RunRow | None, row: TrajectoryRow, speed_scale: float = 1.0,
                 ) -> tuple[ExecutionPlan, None] | tuple[None, str]:
    """The device plan of a stored trajectory on the configured rig now at ``speed_scale``, or why there is none."""
    if run is None or run.result is None:
        return None, f"the run of trajectory {row.id} no longer exists"
    if not row.valid or row.rig != services.rig.name:
        return None, f"trajectory {row.id} is not valid for the configured rig '{services.rig.name}'"
    try:
        trajectory = rebuild(run, row)
    except (ResultError, TrajectoryFormatError) as error:
        return None, f"trajectory {row.id} cannot be rebuilt from run {run.id}: {error}"
    if trajectory.sha256() != row.sha256:
        return None, f"trajectory {row.id} rebuilt from its run hashes to {trajectory.sha256()}, not {row.sha256}"
    try:
        return services.rig.plan(trajectory, speed_scale), None
    except TrajectoryValidationError as error:
        return None, f"trajectory {row.id} fails validation on the rig now: {error}"


@router.get("/trajectories/{trajectory_id}/plan", response_model=PlanPublic, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def read_plan(trajectory_id: PathId, user: Viewer, services: ServicesDep, session: ReadSession,
              speed_scale: SpeedScaleQuery = 1.0) -> PlanPublic:
    """Everything that will move if this trajectory is approved and executed at ``speed_scale``:
    the approach from home, every segment and the retract, in device units, with the hash to
    approve (it covers the speed scale). The hand's initialisation is a procedure of its own."""
    row = get_or_404(session, TrajectoryRow, trajectory_id, "trajectory")
    plan, problem = current_plan(services, session.get(RunRow, row.run_id), row, speed_scale)
    if plan is None:
        raise HTTPException(status.HTTP_409_CONFLICT, problem)
    return services.rig.plan_public(plan)


@router.get("/trajectories/{trajectory_id}/dry-run", response_model=DryRunPublic,
            responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def dry_run(trajectory_id: PathId, user: Operator, services: ServicesDep, session: ReadSession,
            speed_scale: SpeedScaleQuery = 1.0) -> DryRunPublic:
    """Nothing moves: the rig is read (STATUS, pose, finger counts and OT/CT, read-only), then the
    plan at ``speed_scale`` runs through the real drivers against emulators started in that state;
    the answer has the reading, what the plan needs of it, and every command frame it would send."""
    row = get_or_404(session, TrajectoryRow, trajectory_id, "trajectory")
    plan, problem = current_plan(services, session.get(RunRow, row.run_id), row, speed_scale)
    if plan is None:
        raise HTTPException(status.HTTP_409_CONFLICT, problem)
    rig = services.rig
    try:
        with services.executions.reading(f"dry run of trajectory {trajectory_id}") as recorder:
            reading = rig.read(recorder, home_pose=plan.home_pose)
        return rig.dry_run_public(plan, reading, rig.dry_run(plan, reading))
    except RigBusy as busy:
        raise HTTPException(status.HTTP_409_CONFLICT, f"no dry run now: {busy}") from None
    except (HardwareError, OSError) as error:
        log.warning("dry run of trajectory %d: the rig could not be read: %s", trajectory_id, error)
        raise HTTPException(status.HTTP_409_CONFLICT, f"the rig could not be read: {type(error).__name__}: {error}") from None


@router.post("/runs/{run_id}/trajectories", response_model=TrajectoryPublic, status_code=201,
             responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}})
def derive_trajectory(
    run_id: PathId, body: TrajectoryCreate, user: Planner, request: Request, services: ServicesDep, session: WriteSession,
) -> TrajectoryPublic:
    with services.database.read_sessions() as read:
        run = get_or_404(read, RunRow, run_id, "run")
    if run.state != "solved" or run.result is None:
        raise HTTPException(status.HTTP_409_CONFLICT, f"run {run_id} is {run.state}; trajectories come from solved runs")
    try:
        paths = parse_result(run.result).fingertip_paths()
        trajectory = Trajectory.from_paths(paths, mode=body.mode, speed_m_s=body.speed_m_s, accel_m_s2=body.accel_m_s2)
    except (ResultError, TrajectoryFormatError) as error:
        raise HTTPException(status.HTTP_409_CONFLICT, f"result of run {run_id} gives no trajectory: {error}") from None
    report = services.rig.validate(trajectory)
    sha256 = trajectory.sha256()
    with session.begin():
        existing = session.scalars(select(TrajectoryRow).where(TrajectoryRow.run_id == run_id, TrajectoryRow.sha256 == sha256)).first()
        if existing is not None and existing.rig == report.rig:
            return trajectory_public(existing)
        row = TrajectoryRow(
            run_id=run_id, mode=body.mode, speed_m_s=body.speed_m_s, accel_m_s2=body.accel_m_s2, sha256=sha256,
            canonical_json=trajectory.to_canonical_json(), rig=report.rig, valid=report.valid,
            report=report.model_dump_json(), created_by=user.id,
        )
        session.add(row)
        session.flush()
        audit(session, "trajectory.derive", actor=user, target_type="trajectory", target_id=row.id,
              client=client_address(request), run_id=run_id, sha256=sha256, valid=report.valid,
              violations=len(report.violations))
    return trajectory_public(row)


@router.get("/runs/{run_id}/trajectories", response_model=list[TrajectoryPublic], responses={404: {"model": ErrorPublic}})
def list_trajectories(run_id: PathId, user: Viewer, session: ReadSession) -> list[TrajectoryPublic]:
    get_or_404(session, RunRow, run_id, "run")
    rows = session.scalars(select(TrajectoryRow).where(TrajectoryRow.run_id == run_id).order_by(TrajectoryRow.id)).all()
    return [trajectory_public(r) for r in rows]


@router.get("/trajectories/{trajectory_id}", response_model=TrajectoryPublic, responses={404: {"model": ErrorPublic}})
def read_trajectory(trajectory_id: PathId, user: Viewer, session: ReadSession) -> TrajectoryPublic:
    return trajectory_public(get_or_404(session, TrajectoryRow, trajectory_id, "trajectory"))


@router.get("/trajectories/{trajectory_id}/canonical", responses={404: {"model": ErrorPublic}})
def read_canonical(trajectory_id: PathId, user: Viewer, session: ReadSession) -> dict:
    """The canonical form whose SHA-256 (of its compact, sorted JSON text) is the trajectory's hash."""
    return json.loads(get_or_404(session, TrajectoryRow, trajectory_id, "trajectory").canonical_json)
