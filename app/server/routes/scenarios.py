"""Scenarios: create, read, update (optimistic version), list, delete; mesh uploads."""

from __future__ import annotations

import asyncio
import json
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, Response, status
from pydantic import ValidationError
from sqlalchemy import Connection, bindparam, func, select, update
from sqlalchemy.exc import IntegrityError

from app.scenario import AnyScenario, PickupScenario, Scenario, ScenarioError, describe_validation_error
from app.server.audit import audit
from app.server.deps import Planner, ReadSession, ServicesDep, Viewer, WriteSession, client_address
from app.server.meshes import MeshError, MeshFileType, parse_mesh
from app.server.models import MeshRow, ScenarioRow, utc_now
from app.server.routes.common import PathId, first_or_404, get_or_404, public_columns
from app.server.schemas import (
    ErrorPublic, MeshPublic, ScenarioCreate, ScenarioList, ScenarioPublic, ScenarioSummary, ScenarioUpdate,
    integral_floats_as_ints,
)

router = APIRouter(prefix="/scenarios", tags=["scenarios"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})

SCENARIO_PAGE = (select(*public_columns(ScenarioRow, ScenarioSummary)).order_by(ScenarioRow.name)
                 .limit(bindparam("limit")).offset(bindparam("offset")))
SCENARIO_COUNT = select(func.count()).select_from(ScenarioRow)
SCENARIO_EXISTS = select(ScenarioRow.id).where(ScenarioRow.id == bindparam("id"))
SCENARIO_MESHES = select(*public_columns(MeshRow, MeshPublic)).where(MeshRow.scenario_id == bindparam("id")).order_by(MeshRow.id)


def strict_scenario(document: dict[str, Any]) -> AnyScenario:
    """The scenario models in strict mode: what the published ``ScenarioDocument`` schema allows, no more.

    A number must be a JSON number (``true`` or ``"0.01"`` is refused; an integer is fine where a float
    is expected), ``schema`` must be the number 1, and ``base_dir`` is the loader's, never a document's.
    """
    document = integral_floats_as_ints(document)
    if "base_dir" in document:
        raise ScenarioError("base_dir: Extra inputs are not permitted")
    if isinstance(document.get("schema"), bool):  # Literal[1] matches True (True == 1)
        raise ScenarioError("schema: Input should be 1")
    model = PickupScenario if document.get("analysis") == "pickup" else Scenario
    try:
        # JSON mode: arrays are tuples there; NaN/Infinity (Python's JSON extensions) reach the model and are refused by name.
        return model.model_validate_json(json.dumps(document), strict=True)
    except ValidationError as error:
        raise ScenarioError(describe_validation_error(error)) from None


def canonical_document(document: dict[str, Any]) -> str:
    """Validate with the scenario model (strictly); 422 naming the field (prefixed ``document.``)."""
    try:
        scenario = strict_scenario(document)
    except ScenarioError as error:
        message = "; ".join(f"document.{part.strip()}" for part in str(error).split("; "))
        raise HTTPException(422, message) from None
    return json.dumps(scenario.model_dump(mode="json", by_alias=True, exclude_none=True), allow_nan=False)


def public(row: ScenarioRow) -> ScenarioPublic:
    return ScenarioPublic(id=row.id, name=row.name, version=row.version, created_at=row.created_at,
                          updated_at=row.updated_at, document=json.loads(row.document))


@router.get("", response_model=ScenarioList)
async def list_scenarios(
    user: Viewer, services: ServicesDep, limit: Annotated[int, Query(ge=1, le=500)] = 100,
    offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
) -> ScenarioList:
    return await services.database.read(scenario_page, limit, offset)


def scenario_page(connection: Connection, limit: int, offset: int) -> ScenarioList:
    rows = connection.execute(SCENARIO_PAGE, {"limit": limit, "offset": offset})
    return ScenarioList(data=[ScenarioSummary.model_validate(r) for r in rows], count=connection.scalar(SCENARIO_COUNT) or 0)


@router.post("", response_model=ScenarioPublic, status_code=201, responses={409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}})
def create_scenario(body: ScenarioCreate, user: Planner, request: Request, session: WriteSession) -> ScenarioPublic:
    document = canonical_document(body.document)
    row = ScenarioRow(name=body.name, document=document, created_by=user.id)
    try:
        with session.begin():
            session.add(row)
            session.flush()
            audit(session, "scenario.create", actor=user, target_type="scenario", target_id=row.id,
                  client=client_address(request), name=body.name)
    except IntegrityError:
        raise HTTPException(status.HTTP_409_CONFLICT, f"name: a scenario named {body.name!r} exists") from None
    return public(row)


@router.get("/{scenario_id}", response_model=ScenarioPublic, responses={404: {"model": ErrorPublic}})
def read_scenario(scenario_id: PathId, user: Viewer, session: ReadSession) -> ScenarioPublic:
    return public(get_or_404(session, ScenarioRow, scenario_id, "scenario"))


@router.put("/{scenario_id}", response_model=ScenarioPublic,
            responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}, 422: {"model": ErrorPublic}})
def update_scenario(scenario_id: PathId, body: ScenarioUpdate, user: Planner, request: Request, session: WriteSession) -> ScenarioPublic:
    values: dict[str, Any] = {"version": body.version + 1, "updated_at": utc_now()}
    if body.document is not None:
        values["document"] = canonical_document(body.document)
    if body.name is not None:
        values["name"] = body.name
    try:
        with session.begin():
            get_or_404(session, ScenarioRow, scenario_id, "scenario")
            changed = session.execute(
                update(ScenarioRow).where(ScenarioRow.id == scenario_id, ScenarioRow.version == body.version).values(**values)
            ).rowcount
            if changed != 1:
                raise HTTPException(status.HTTP_409_CONFLICT, f"version: scenario {scenario_id} is not at version {body.version} any more")
            audit(session, "scenario.update", actor=user, target_type="scenario", target_id=scenario_id,
                  client=client_address(request), version=body.version + 1, fields=sorted(k for k in ("name", "document") if k in values))
    except IntegrityError:
        raise HTTPException(status.HTTP_409_CONFLICT, f"name: a scenario named {body.name!r} exists") from None
    with session.begin():
        return public(get_or_404(session, ScenarioRow, scenario_id, "scenario"))


@router.delete("/{scenario_id}", status_code=204, responses={404: {"model": ErrorPublic}})
def delete_scenario(scenario_id: PathId, user: Planner, request: Request, session: WriteSession) -> Response:
    with session.begin():
        row = get_or_404(session, ScenarioRow, scenario_id, "scenario")
        session.delete(row)
        audit(session, "scenario.delete", actor=user, target_type="scenario", target_id=scenario_id,
              client=client_address(request), name=row.name)
    return Response(status_code=204)


def mesh_public(row: MeshRow) -> MeshPublic:
    return MeshPublic(id=row.id, scenario_id=row.scenario_id, file_type=row.file_type, size_bytes=row.size_bytes,  # type: ignore[arg-type]
                      sha256=row.sha256, vertex_count=row.vertex_count, face_count=row.face_count,
                      bounds_m=json.loads(row.bounds_m), created_at=row.created_at)


# The file format is the body's media type (IANA model/stl, model/obj). Clients of the first API
# version send application/octet-stream with ?file_type=stl|obj; that still works, unpublished.
MESH_MEDIA_TYPES: dict[str, MeshFileType] = {"model/stl": "stl", "model/obj": "obj"}
MESH_UPLOAD_BODY = {
    "requestBody": {"required": True, "description": "the mesh file's bytes; 422 if they do not parse as a mesh of that format", "content": {
        "model/stl": {"schema": {"type": "string", "format": "binary", "description": "binary or ASCII STL"}},
        "model/obj": {"schema": {"type": "string", "format": "binary", "description": "Wavefront OBJ (UTF-8 text)"}},
    }},
}


def mesh_file_type(request: Request, legacy_file_type: MeshFileType | None) -> MeshFileType:
    media_type = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    file_type = MESH_MEDIA_TYPES.get(media_type)
    if file_type is None and media_type in ("", "application/octet-stream") and legacy_file_type is not None:
        return legacy_file_type
    if file_type is None or legacy_file_type not in (None, file_type):
        raise HTTPException(status.HTTP_415_UNSUPPORTED_MEDIA_TYPE,
                            f"Content-Type: send a mesh as model/stl or model/obj, not {media_type or 'no media type'}"
                            + (f" with file_type={legacy_file_type}" if legacy_file_type else ""))
    return file_type


@router.post(
    "/{scenario_id}/meshes", response_model=MeshPublic, status_code=201, openapi_extra=MESH_UPLOAD_BODY,
    responses={404: {"model": ErrorPublic}, 413: {"model": ErrorPublic}, 415: {"model": ErrorPublic},
               422: {"model": ErrorPublic, "description": "the bytes are not a valid mesh of that format (malformed, "
                                                          "not finite, no triangles, more than max_mesh_faces)"}},
)
async def upload_mesh(
    scenario_id: PathId, user: Planner, request: Request, services: ServicesDep,
    file_type: Annotated[MeshFileType | None, Query(include_in_schema=False)] = None,
) -> MeshPublic:
    """The mesh file as the body, its format as the media type (``model/stl``, ``model/obj``; anything else
    is 415); limited to ``max_mesh_bytes`` (413)."""
    file_type = mesh_file_type(request, file_type)
    data = await request.body()  # the body-size middleware has capped it at max_mesh_bytes (413)
    try:
        parsed = await asyncio.to_thread(parse_mesh, data, file_type, services.settings.max_mesh_faces)
    except MeshError as error:
        raise HTTPException(422, str(error)) from None

    def store() -> MeshPublic:
        with services.database.write_sessions.begin() as session:
            get_or_404(session, ScenarioRow, scenario_id, "scenario")
            row = MeshRow(scenario_id=scenario_id, file_type=file_type, size_bytes=len(data), sha256=parsed.sha256,
                          vertex_count=len(parsed.vertices), face_count=len(parsed.faces),
                          bounds_m=json.dumps(parsed.bounds_m, allow_nan=False), data=data, created_by=user.id)
            session.add(row)
            session.flush()
            audit(session, "mesh.upload", actor=user, target_type="scenario", target_id=scenario_id,
                  client=client_address(request), mesh_id=row.id, sha256=parsed.sha256, faces=len(parsed.faces))
            return mesh_public(row)

    return await asyncio.to_thread(store)


@router.get("/{scenario_id}/meshes", response_model=list[MeshPublic], responses={404: {"model": ErrorPublic}})
async def list_meshes(scenario_id: PathId, user: Viewer, services: ServicesDep) -> list[MeshPublic]:
    return await services.database.read(scenario_meshes, scenario_id)


def scenario_meshes(connection: Connection, scenario_id: int) -> list[MeshPublic]:
    first_or_404(connection, SCENARIO_EXISTS, scenario_id, "scenario")
    return [mesh_public(r) for r in connection.execute(SCENARIO_MESHES, {"id": scenario_id})]
