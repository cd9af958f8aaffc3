"""Scenarios: create, read, update (optimistic version), list, delete; mesh uploads (the rules are
``app.server.services.scenarios``; a mesh's format is the body's media type, negotiated here)."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, Response, status
from sqlalchemy import Connection, bindparam, func, select

from app.server.deps import Planner, ReadSession, ServicesDep, Viewer, WriteSession, client_address
from app.server.meshes import MeshFileType
from app.server.models import MeshRow, ScenarioRow
from app.server.routes.common import PathId, first_or_404, public_columns
from app.server.schemas import (
    ErrorPublic,
    MeshPublic,
    ScenarioCreate,
    ScenarioList,
    ScenarioPublic,
    ScenarioSummary,
    ScenarioUpdate,
)
from app.server.services import scenarios
from app.server.services.scenarios import mesh_public

router = APIRouter(prefix="/scenarios", tags=["scenarios"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})

SCENARIO_PAGE = (
    select(*public_columns(ScenarioRow, ScenarioSummary)).order_by(ScenarioRow.name).limit(bindparam("limit")).offset(bindparam("offset"))
)
SCENARIO_COUNT = select(func.count()).select_from(ScenarioRow)
SCENARIO_EXISTS = select(ScenarioRow.id).where(ScenarioRow.id == bindparam("id"))
SCENARIO_MESHES = select(*public_columns(MeshRow, MeshPublic)).where(MeshRow.scenario_id == bindparam("id")).order_by(MeshRow.id)


@router.get("", response_model=ScenarioList)
async def list_scenarios(
    user: Viewer,
    services: ServicesDep,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
) -> ScenarioList:
    return await services.database.read(scenario_page, limit, offset)


def scenario_page(connection: Connection, limit: int, offset: int) -> ScenarioList:
    rows = connection.execute(SCENARIO_PAGE, {"limit": limit, "offset": offset})
    return ScenarioList(data=[ScenarioSummary.model_validate(r) for r in rows], count=connection.scalar(SCENARIO_COUNT) or 0)


@router.post("", response_model=ScenarioPublic, status_code=201, responses={409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}})
def create_scenario(body: ScenarioCreate, user: Planner, request: Request, session: WriteSession) -> ScenarioPublic:
    return scenarios.create(session, body, user, client_address(request))


@router.get("/{scenario_id}", response_model=ScenarioPublic, responses={404: {"model": ErrorPublic}})
def read_scenario(scenario_id: PathId, user: Viewer, session: ReadSession) -> ScenarioPublic:
    return scenarios.read(session, scenario_id)


@router.put(
    "/{scenario_id}",
    response_model=ScenarioPublic,
    responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}},
)
def update_scenario(scenario_id: PathId, body: ScenarioUpdate, user: Planner, request: Request, session: WriteSession) -> ScenarioPublic:
    return scenarios.change(session, scenario_id, body, user, client_address(request))


@router.delete("/{scenario_id}", status_code=204, responses={404: {"model": ErrorPublic}})
def delete_scenario(scenario_id: PathId, user: Planner, request: Request, session: WriteSession) -> Response:
    scenarios.delete(session, scenario_id, user, client_address(request))
    return Response(status_code=204)


# The file format is the body's media type (IANA model/stl, model/obj). Clients of the first API
# version send application/octet-stream with ?file_type=stl|obj; that still works, unpublished.
MESH_MEDIA_TYPES: dict[str, MeshFileType] = {"model/stl": "stl", "model/obj": "obj"}
MESH_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": "the mesh file's bytes; 422 if they do not parse as a mesh of that format",
        "content": {
            "model/stl": {"schema": {"type": "string", "format": "binary", "description": "binary or ASCII STL"}},
            "model/obj": {"schema": {"type": "string", "format": "binary", "description": "Wavefront OBJ (UTF-8 text)"}},
        },
    },
}


def mesh_file_type(request: Request, legacy_file_type: MeshFileType | None) -> MeshFileType:
    media_type = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    file_type = MESH_MEDIA_TYPES.get(media_type)
    if file_type is None and media_type in ("", "application/octet-stream") and legacy_file_type is not None:
        return legacy_file_type
    if file_type is None or legacy_file_type not in (None, file_type):
        raise HTTPException(
            status.HTTP_415_UNSUPPORTED_MEDIA_TYPE,
            f"Content-Type: send a mesh as model/stl or model/obj, not {media_type or 'no media type'}"
            + (f" with file_type={legacy_file_type}" if legacy_file_type else ""),
        )
    return file_type


@router.post(
    "/{scenario_id}/meshes",
    response_model=MeshPublic,
    status_code=201,
    openapi_extra=MESH_UPLOAD_BODY,
    responses={
        404: {"model": ErrorPublic},
        413: {"model": ErrorPublic},
        415: {"model": ErrorPublic},
        422: {
            "model": ErrorPublic,
            "description": "the bytes are not a valid mesh of that format (malformed, not finite, no triangles, more than max_mesh_faces)",
        },
    },
)
async def upload_mesh(
    scenario_id: PathId,
    user: Planner,
    request: Request,
    services: ServicesDep,
    file_type: Annotated[MeshFileType | None, Query(include_in_schema=False)] = None,
) -> MeshPublic:
    """The mesh file as the body, its format as the media type (``model/stl``, ``model/obj``; anything else
    is 415); limited to ``max_mesh_bytes`` (413)."""
    file_type = mesh_file_type(request, file_type)
    data = await request.body()  # the body-size middleware has capped it at max_mesh_bytes (413)
    return await asyncio.to_thread(scenarios.add_mesh, services, scenario_id, data, file_type, user, client_address(request))


@router.get("/{scenario_id}/meshes", response_model=list[MeshPublic], responses={404: {"model": ErrorPublic}})
async def list_meshes(scenario_id: PathId, user: Viewer, services: ServicesDep) -> list[MeshPublic]:
    return await services.database.read(scenario_meshes, scenario_id)


def scenario_meshes(connection: Connection, scenario_id: int) -> list[MeshPublic]:
    first_or_404(connection, SCENARIO_EXISTS, scenario_id, "scenario")
    return [mesh_public(r) for r in connection.execute(SCENARIO_MESHES, {"id": scenario_id})]
