"""Scenarios: documents validated strictly against the published schema, unique names, optimistic
versions (an update names the version it read), and the meshes uploaded for them."""

from __future__ import annotations

import json
from typing import Any

from pydantic import ValidationError
from sqlalchemy import update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.scenario import AnyScenario, PickupScenario, Scenario, ScenarioError, describe_validation_error
from app.server.audit import audit
from app.server.meshes import MeshError, MeshFileType, parse_mesh
from app.server.models import MeshRow, ScenarioRow, utc_now
from app.server.principals import Principal
from app.server.schemas import MeshPublic, ScenarioCreate, ScenarioPublic, ScenarioUpdate, integral_floats_as_ints
from app.server.services import Services
from app.server.services.refusals import Refusal, conflict, found, invalid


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
    """Validate with the scenario model (strictly); ``INVALID`` naming the field (prefixed ``document.``)."""
    try:
        scenario = strict_scenario(document)
    except ScenarioError as error:
        raise invalid("; ".join(f"document.{part.strip()}" for part in str(error).split("; "))) from None
    return json.dumps(scenario.model_dump(mode="json", by_alias=True, exclude_none=True), allow_nan=False)


def scenario_public(row: ScenarioRow) -> ScenarioPublic:
    return ScenarioPublic(
        id=row.id,
        name=row.name,
        version=row.version,
        created_at=row.created_at,
        updated_at=row.updated_at,
        document=json.loads(row.document),
    )


def name_taken(name: str | None) -> Refusal:
    return conflict(f"name: a scenario named {name!r} exists")


def create(session: Session, body: ScenarioCreate, user: Principal, client: str) -> ScenarioPublic:
    document = canonical_document(body.document)
    row = ScenarioRow(name=body.name, document=document, created_by=user.id)
    try:
        with session.begin():
            session.add(row)
            session.flush()
            audit(session, "scenario.create", actor=user, target_type="scenario", target_id=row.id, client=client, name=body.name)
    except IntegrityError:
        raise name_taken(body.name) from None
    return scenario_public(row)


def read(session: Session, scenario_id: int) -> ScenarioPublic:
    return scenario_public(found(session, ScenarioRow, scenario_id, "scenario"))


def change(session: Session, scenario_id: int, body: ScenarioUpdate, user: Principal, client: str) -> ScenarioPublic:
    """Rename and/or replace the document of version ``body.version``; ``CONFLICT`` if the scenario moved on since."""
    values: dict[str, Any] = {"version": body.version + 1, "updated_at": utc_now()}
    if body.document is not None:
        values["document"] = canonical_document(body.document)
    if body.name is not None:
        values["name"] = body.name
    try:
        with session.begin():
            found(session, ScenarioRow, scenario_id, "scenario")
            changed = session.execute(
                update(ScenarioRow).where(ScenarioRow.id == scenario_id, ScenarioRow.version == body.version).values(**values)
            ).rowcount
            if changed != 1:
                raise conflict(f"version: scenario {scenario_id} is not at version {body.version} any more")
            audit(
                session,
                "scenario.update",
                actor=user,
                target_type="scenario",
                target_id=scenario_id,
                client=client,
                version=body.version + 1,
                fields=sorted(k for k in ("name", "document") if k in values),
            )
    except IntegrityError:
        raise name_taken(body.name) from None
    with session.begin():
        return scenario_public(found(session, ScenarioRow, scenario_id, "scenario"))


def delete(session: Session, scenario_id: int, user: Principal, client: str) -> None:
    with session.begin():
        row = found(session, ScenarioRow, scenario_id, "scenario")
        session.delete(row)
        audit(session, "scenario.delete", actor=user, target_type="scenario", target_id=scenario_id, client=client, name=row.name)


def mesh_public(row: MeshRow) -> MeshPublic:
    return MeshPublic(
        id=row.id,
        scenario_id=row.scenario_id,
        file_type=row.file_type,
        size_bytes=row.size_bytes,  # type: ignore[arg-type]
        sha256=row.sha256,
        vertex_count=row.vertex_count,
        face_count=row.face_count,
        bounds_m=json.loads(row.bounds_m),
        created_at=row.created_at,
    )


def add_mesh(services: Services, scenario_id: int, data: bytes, file_type: MeshFileType, user: Principal, client: str) -> MeshPublic:
    """Store a mesh file of the scenario; ``INVALID`` unless the bytes parse as a mesh of ``file_type``
    (finite, with triangles, at most ``max_mesh_faces``). Blocking: call it off the event loop."""
    try:
        parsed = parse_mesh(data, file_type, services.settings.max_mesh_faces)
    except MeshError as error:
        raise invalid(str(error)) from None
    with services.database.write_sessions.begin() as session:
        found(session, ScenarioRow, scenario_id, "scenario")
        row = MeshRow(
            scenario_id=scenario_id,
            file_type=file_type,
            size_bytes=len(data),
            sha256=parsed.sha256,
            vertex_count=len(parsed.vertices),
            face_count=len(parsed.faces),
            bounds_m=json.dumps(parsed.bounds_m, allow_nan=False),
            data=data,
            created_by=user.id,
        )
        session.add(row)
        session.flush()
        audit(
            session,
            "mesh.upload",
            actor=user,
            target_type="scenario",
            target_id=scenario_id,
            client=client,
            mesh_id=row.id,
            sha256=parsed.sha256,
            faces=len(parsed.faces),
        )
        return mesh_public(row)
