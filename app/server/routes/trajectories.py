"""Trajectories derived from a solved run: canonical form, SHA-256, the rig validation report, the
device plan at a chosen speed scale and its dry run (the rules are ``app.server.services.trajectories``)."""

from __future__ import annotations

import json

from fastapi import APIRouter, Request

from app.server.deps import Operator, Planner, ReadSession, ServicesDep, Viewer, WriteSession, client_address
from app.server.models import TrajectoryRow
from app.server.routes.common import PathId, SpeedScaleQuery
from app.server.schemas import DryRunPublic, ErrorPublic, PlanPublic, TrajectoryCreate, TrajectoryPublic
from app.server.services import trajectories
from app.server.services.refusals import found

router = APIRouter(tags=["trajectories"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})


@router.get(
    "/trajectories/{trajectory_id}/plan", response_model=PlanPublic, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}}
)
def read_plan(
    trajectory_id: PathId, user: Viewer, services: ServicesDep, session: ReadSession, speed_scale: SpeedScaleQuery = 1.0
) -> PlanPublic:
    """Everything that will move if this trajectory is approved and executed at ``speed_scale``:
    the approach from home, every segment and the retract, in device units, with the hash to
    approve (it covers the speed scale). The hand's initialisation is a procedure of its own."""
    return trajectories.review_plan(services, session, trajectory_id, speed_scale)


@router.get(
    "/trajectories/{trajectory_id}/dry-run",
    response_model=DryRunPublic,
    responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}},
)
def dry_run(
    trajectory_id: PathId, user: Operator, services: ServicesDep, session: ReadSession, speed_scale: SpeedScaleQuery = 1.0
) -> DryRunPublic:
    """Nothing moves: the rig is read (STATUS, pose, finger counts and OT/CT, read-only), then the
    plan at ``speed_scale`` runs through the real drivers against emulators started in that state;
    the answer has the reading, what the plan needs of it, and every command frame it would send."""
    return trajectories.dry_run(services, session, trajectory_id, speed_scale)


@router.post(
    "/runs/{run_id}/trajectories",
    response_model=TrajectoryPublic,
    status_code=201,
    responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}},
)
def derive_trajectory(
    run_id: PathId,
    body: TrajectoryCreate,
    user: Planner,
    request: Request,
    services: ServicesDep,
    session: WriteSession,
) -> TrajectoryPublic:
    return trajectories.derive(services, session, run_id, body, user, client_address(request))


@router.get("/runs/{run_id}/trajectories", response_model=list[TrajectoryPublic], responses={404: {"model": ErrorPublic}})
def list_trajectories(run_id: PathId, user: Viewer, session: ReadSession) -> list[TrajectoryPublic]:
    return trajectories.trajectories_of(session, run_id)


@router.get("/trajectories/{trajectory_id}", response_model=TrajectoryPublic, responses={404: {"model": ErrorPublic}})
def read_trajectory(trajectory_id: PathId, user: Viewer, session: ReadSession) -> TrajectoryPublic:
    return trajectories.trajectory_public(found(session, TrajectoryRow, trajectory_id, "trajectory"))


@router.get("/trajectories/{trajectory_id}/canonical", responses={404: {"model": ErrorPublic}})
def read_canonical(trajectory_id: PathId, user: Viewer, session: ReadSession) -> dict:
    """The canonical form whose SHA-256 (of its compact, sorted JSON text) is the trajectory's hash."""
    return json.loads(found(session, TrajectoryRow, trajectory_id, "trajectory").canonical_json)
