"""Scenarios CRUD, validation (422 naming the field, also for NaN/Infinity/huge numbers), mesh uploads."""

from __future__ import annotations

import json
import struct

import pytest
import trimesh
from hypothesis import HealthCheck, given, settings, strategies as st

from tests.server.console import EXAMPLES, console, fast_settings

EXAMPLE = json.loads((EXAMPLES / "resist_convex.json").read_text())


def test_crud_with_optimistic_versions(app_console):
    client, admin = app_console.client, app_console.admin
    created = client.post("/api/v1/scenarios", headers=admin, json={"name": "egg", "document": EXAMPLE})
    assert created.status_code == 201
    body = created.json()
    assert body["version"] == 1 and body["document"]["material"]["E"] == EXAMPLE["material"]["E"]
    assert client.post("/api/v1/scenarios", headers=admin, json={"name": "egg", "document": EXAMPLE}).status_code == 409
    softer = {**EXAMPLE, "material": {**EXAMPLE["material"], "E": 5.0e4}}
    updated = client.put(f"/api/v1/scenarios/{body['id']}", headers=admin, json={"version": 1, "document": softer})
    assert updated.status_code == 200 and updated.json()["version"] == 2 and updated.json()["document"]["material"]["E"] == 5.0e4
    stale = client.put(f"/api/v1/scenarios/{body['id']}", headers=admin, json={"version": 1, "name": "egg-2"})
    assert stale.status_code == 409 and "version" in stale.json()["detail"]
    names = [s["name"] for s in client.get("/api/v1/scenarios", headers=admin).json()["data"]]
    assert names == sorted(names) and "egg" in names
    assert client.delete(f"/api/v1/scenarios/{body['id']}", headers=admin).status_code == 204
    assert client.get(f"/api/v1/scenarios/{body['id']}", headers=admin).status_code == 404
    assert client.delete(f"/api/v1/scenarios/{body['id']}", headers=admin).status_code == 404
    actions = [a["action"] for a in app_console.audit() if a["target_type"] == "scenario" and a["target_id"] == body["id"]]
    assert actions == ["scenario.delete", "scenario.update", "scenario.create"]


@pytest.mark.parametrize(
    "field, value, named",
    [
        ("material.nu", 0.7, "document.material.nu"),
        ("material.E", -1.0, "document.material.E"),
        ("fingers.F1.mu", "high", "document.fingers.F1.mu"),
    ],
)
def test_invalid_documents_get_422_naming_the_field(app_console, field, value, named):
    document = json.loads(json.dumps(EXAMPLE))
    *parents, leaf = field.split(".")
    target = document
    for part in parents:
        target = target[part]
    target[leaf] = value
    response = app_console.client.post("/api/v1/scenarios", headers=app_console.admin, json={"name": "bad", "document": document})
    assert response.status_code == 422 and named in response.json()["detail"], response.text


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e999", "-1e999"])
def test_non_finite_numbers_in_raw_json_get_422_never_500(app_console, literal):
    document = {**EXAMPLE, "material": {**EXAMPLE["material"], "E": "__E__"}}
    text = json.dumps({"name": "nan", "document": document}).replace('"__E__"', literal)
    assert literal in text
    response = app_console.client.post("/api/v1/scenarios", headers={**app_console.admin, "Content-Type": "application/json"}, content=text)
    assert response.status_code == 422 and "document.material.E" in response.json()["detail"], response.text
    trajectory = app_console.client.post(
        "/api/v1/runs/1/trajectories",
        headers={**app_console.admin, "Content-Type": "application/json"},
        content=f'{{"speed_m_s": {literal}}}',
    )
    assert trajectory.status_code == 422 and "speed_m_s" in trajectory.json()["detail"]


def test_huge_integers_and_ids_get_422(app_console):
    client, admin = app_console.client, app_console.admin
    assert client.get(f"/api/v1/scenarios/{10**30}", headers=admin).status_code == 422
    assert client.post("/api/v1/runs", headers=admin, json={"scenario_id": 10**30}).status_code == 422
    assert client.get("/api/v1/runs", headers=admin, params={"limit": "1e999"}).status_code == 422


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(min_value=-(10**40), max_value=10**40)))
def test_any_number_in_a_float_field_is_accepted_or_422(app_console, value):
    document = json.loads(json.dumps(EXAMPLE))
    document["fingers"]["F1"]["tip_radius"] = value
    text = json.dumps({"name": "h", "document": document})
    response = app_console.client.post("/api/v1/scenarios", headers={**app_console.admin, "Content-Type": "application/json"}, content=text)
    assert response.status_code in (201, 409, 422), response.text


def box_stl() -> bytes:
    return trimesh.creation.box(extents=(0.04, 0.03, 0.01)).export(file_type="stl")


def upload(app_console, data: bytes, file_type: str = "stl", scenario_id: int = 1):
    return app_console.client.post(
        f"/api/v1/scenarios/{scenario_id}/meshes",
        params={"file_type": file_type},
        headers={**app_console.admin, "Content-Type": "application/octet-stream"},
        content=data,
    )


def test_mesh_uploads_stl_and_obj(app_console):
    stl = upload(app_console, box_stl())
    assert stl.status_code == 201, stl.text
    assert stl.json()["face_count"] == 12 and stl.json()["bounds_m"][1] == pytest.approx([0.02, 0.015, 0.005])
    obj = upload(app_console, trimesh.creation.icosphere(subdivisions=1, radius=0.01).export(file_type="obj").encode(), "obj")
    assert obj.status_code == 201 and obj.json()["face_count"] == 80
    listed = app_console.client.get("/api/v1/scenarios/1/meshes", headers=app_console.admin).json()
    assert [m["file_type"] for m in listed] == ["stl", "obj"]
    assert upload(app_console, box_stl(), scenario_id=999).status_code == 404


def test_mesh_limits(tmp_path):
    with console(fast_settings(tmp_path / "data", max_mesh_bytes=4096, max_mesh_faces=50)) as running:
        data = box_stl()
        truncated = data[:-10]
        assert upload(running, truncated).status_code == 422
        assert "84 + 50" in upload(running, truncated).json()["detail"] or "must be" in upload(running, truncated).json()["detail"]
        lying = data[:80] + struct.pack("<I", 10**9) + data[84:]
        assert upload(running, lying).status_code == 422
        sphere = trimesh.creation.icosphere(subdivisions=1).export(file_type="stl")  # 80 faces > 50, 4084 bytes
        too_many = upload(running, sphere)
        assert too_many.status_code == 422 and "limit of 50" in too_many.json()["detail"]
        assert upload(running, b"\0" * 5000).status_code == 413
        streamed = running.client.post(
            "/api/v1/scenarios/1/meshes",
            params={"file_type": "stl"},
            headers={**running.admin, "Content-Type": "application/octet-stream"},
            content=iter([b"\0" * 1000] * 6),
        )
        assert streamed.status_code == 413
        assert upload(running, b"PK\x03\x04zipfile", "zip").status_code == 422
        assert upload(running, b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n", "obj").status_code == 422
        assert upload(running, b"", "obj").status_code == 422


def test_general_body_limit_is_413(tmp_path):
    with console(fast_settings(tmp_path / "data", max_body_bytes=2048)) as running:
        big = {"name": "big", "document": {**EXAMPLE, "description": "x" * 5000}}
        assert running.client.post("/api/v1/scenarios", headers=running.admin, json=big).status_code == 413
