"""The API contract, case by case: what schemathesis found (or could find) pinned down as regressions.

Strict numbers at the boundary; 413 for an oversize body however it is sent; OPTIONS and other
methods on API paths; the mesh upload's media types; scenario documents published as the scenario
models' JSON Schema, cross-field rules included, and that schema agreeing with the server.
"""

from __future__ import annotations

import base64
import json
import select
import socket
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import jsonschema_rs
import pytest

from tests.server.console import EXAMPLES, REQUEST_TIMEOUT_S, Console, console, fast_settings, live_server

EXAMPLE = json.loads((EXAMPLES / "resist_convex.json").read_text())
PNG = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAAAAAA6fptVAAAACklEQVR4nGNgAAAAAgABSK+kcQAAAABJRU5ErkJggg==")  # 1x1


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    with console(fast_settings(tmp_path_factory.mktemp("contract") / "data")) as running:
        yield running


@pytest.fixture(scope="module")
def published(api) -> dict:
    return api.client.get("/api/v1/openapi.json").json()


def with_value(document: dict, path: str, value: object) -> dict:
    copy = json.loads(json.dumps(document))
    *parents, last = path.split(".")
    target = copy
    for key in parents:
        target = target.setdefault(key, {})
    target[last] = value
    return copy


# --------------------------------------------------------------------------- strict numbers


@pytest.mark.parametrize("value", [True, False, "0.01", "1", None])
def test_a_bool_or_string_is_not_a_speed(api, value):
    response = api.client.post("/api/v1/runs/1/trajectories", headers=api.admin, json={"speed_m_s": value})
    assert response.status_code == 422, response.text
    assert response.json()["detail"].startswith("body.speed_m_s: Input should be a valid number"), response.text


@pytest.mark.parametrize(
    "body, field",
    [
        ({"scenario_id": True}, "body.scenario_id"),
        ({"scenario_id": "1"}, "body.scenario_id"),
        ({"scenario_id": 1.5}, "body.scenario_id"),
    ],
)
def test_a_bool_string_or_fraction_is_not_an_id(api, body, field):
    response = api.client.post("/api/v1/runs", headers=api.admin, json=body)
    assert response.status_code == 422 and response.json()["detail"].startswith(f"{field}: Input should be a valid integer"), response.text


def test_json_integers_and_integral_numbers_are_numbers(api):
    # 1 for a float and 5.0 for an integer are the same JSON numbers JSON Schema says they are.
    response = api.client.put("/api/v1/scenarios/999999", headers=api.admin, json={"version": 5.0, "name": "x"})
    assert response.status_code == 404, response.text
    document = with_value(with_value(EXAMPLE, "material.thickness", 1), "solver.max_events", 100.0)
    created = api.client.post("/api/v1/scenarios", headers=api.admin, json={"name": "integral-numbers", "document": document})
    assert created.status_code == 201, created.text
    assert created.json()["document"]["material"]["thickness"] == 1.0 and created.json()["document"]["solver"]["max_events"] == 100


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("material.E", True, "document.material.E: Input should be a valid number"),
        ("material.E", "2e5", "document.material.E: Input should be a valid number"),
        ("fingers.F1.node", True, "document.fingers.F1.node: Input should be a valid integer"),
        ("schema", True, "document.schema: Input should be 1"),
        ("material.nu", 0.7, "document.material.nu: Input should be less than 0.5"),
    ],
)
def test_scenario_documents_are_read_strictly(api, path, value, message):
    document = with_value(EXAMPLE, path, value)
    response = api.client.post("/api/v1/scenarios", headers=api.admin, json={"name": "strict", "document": document})
    assert response.status_code == 422 and message in response.json()["detail"], response.text


def test_a_document_cannot_set_the_loaders_base_dir(api):
    response = api.client.post("/api/v1/scenarios", headers=api.admin, json={"name": "b", "document": {**EXAMPLE, "base_dir": "/"}})
    assert response.status_code == 422 and "document.base_dir" in response.json()["detail"]


def test_confirm_must_be_true_itself(api):
    body = {"trajectory_id": 1, "trajectory_sha256": "0" * 64, "plan_sha256": "0" * 64}
    for value in (1, "true"):
        response = api.client.post("/api/v1/approvals", headers=api.admin, json={**body, "confirm": value})
        assert response.status_code == 422 and "body.confirm: Input should be true" in response.json()["detail"], response.text


# --------------------------------------------------------------------------- 413 however the body is sent


def raw_request(url: str, head: str, chunks, token: str) -> tuple[int, bytes]:
    """Send a request by hand, reading the answer as soon as the server gives one (it may stop reading)."""
    parts = urlsplit(url)
    with socket.create_connection((parts.hostname, parts.port), timeout=REQUEST_TIMEOUT_S) as connection:
        connection.sendall(
            f"{head}\r\nHost: {parts.netloc}\r\nAuthorization: Bearer {token}\r\n"
            "Content-Type: application/json\r\nConnection: close\r\n\r\n".encode()
        )
        for chunk in chunks:
            if select.select([connection], [], [], 0)[0]:  # answered already: stop sending
                break
            try:
                connection.sendall(chunk)
            except (BrokenPipeError, ConnectionResetError):
                break
        answer = b""
        try:
            while data := connection.recv(65536):
                answer += data
        except ConnectionResetError:
            pass
    return int(answer.split(b" ", 2)[1]), answer


def chunked(total: int, size: int = 256 * 1024):
    sent = 0
    while sent < total:
        piece = b" " * min(size, total - sent)
        sent += len(piece)
        yield f"{len(piece):x}\r\n".encode() + piece + b"\r\n"
    yield b"0\r\n\r\n"


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    with (
        live_server(fast_settings(tmp_path_factory.mktemp("served") / "data")) as (url, announcements),
        httpx.Client(base_url=url, timeout=REQUEST_TIMEOUT_S) as client,
    ):
        yield url, Console(client, announcements).admin["Authorization"].split()[1]


@pytest.mark.parametrize("path", ["/api/v1/scenarios", "/api/v1/scenarios/1/meshes"])
def test_a_chunked_20_mb_body_is_413(served, path):
    url, token = served
    status, answer = raw_request(url, f"POST {path} HTTP/1.1\r\nTransfer-Encoding: chunked", chunked(20 * 1024 * 1024), token)
    assert status == 413, answer[:300]
    assert b"larger than the limit" in answer


def test_a_declared_oversize_body_is_413_before_it_is_sent(served):
    url, token = served
    status, answer = raw_request(url, f"POST /api/v1/scenarios HTTP/1.1\r\nContent-Length: {20 * 1024 * 1024}", [], token)
    assert status == 413, answer[:300]


def test_a_chunked_body_within_the_limit_reaches_the_route(served):
    url, token = served
    body = json.dumps({"name": "chunked", "document": EXAMPLE}).encode()
    pieces = [f"{len(body[i : i + 100]):x}\r\n".encode() + body[i : i + 100] + b"\r\n" for i in range(0, len(body), 100)]
    status, answer = raw_request(url, "POST /api/v1/scenarios HTTP/1.1\r\nTransfer-Encoding: chunked", [*pieces, b"0\r\n\r\n"], token)
    assert status == 201, answer[:500]


def test_oversize_is_documented_413_everywhere(published):
    for path, item in published["paths"].items():
        for method, operation in item.items():
            assert "413" in operation["responses"], (method, path)


# --------------------------------------------------------------------------- OPTIONS and other methods


def declared_methods(published: dict, path: str) -> set[str]:
    return {method.upper() for method in published["paths"][path]}


@pytest.mark.parametrize(
    "template, concrete",
    [
        ("/api/v1/scenarios", "/api/v1/scenarios"),
        ("/api/v1/scenarios/{scenario_id}", "/api/v1/scenarios/1"),
        ("/api/v1/runs/{run_id}/trajectories", "/api/v1/runs/12345/trajectories"),
        ("/api/v1/stop", "/api/v1/stop"),
    ],
)
def test_options_on_an_api_path_is_204_with_the_documented_methods(api, published, template, concrete):
    response = api.client.options(concrete, headers={"Origin": "https://elsewhere.example", "Access-Control-Request-Method": "POST"})
    assert response.status_code == 204, response.text
    assert set(response.headers["allow"].split(", ")) == declared_methods(published, template) | {"OPTIONS"}
    assert not [h for h in response.headers if h.lower().startswith("access-control-")]  # same-origin console: no CORS


def test_an_undeclared_method_is_405_with_allow(api, published):
    response = api.client.delete("/api/v1/scenarios", headers=api.admin)
    assert response.status_code == 405 and response.headers["content-type"] == "application/json"
    assert set(response.headers["allow"].split(", ")) == declared_methods(published, "/api/v1/scenarios") | {"OPTIONS"}
    assert api.client.request("PATCH", "/api/v1/runs/1", headers=api.admin).headers["allow"] == "GET, OPTIONS"


def test_unknown_api_paths_are_json_404_and_the_console_is_still_served(api):
    response = api.client.get("/api/v1/no-such-thing", headers=api.admin)
    assert response.status_code == 404 and response.json()["detail"].startswith("no API path")
    assert api.client.options("/api/v1/no-such-thing").status_code == 404
    assert api.client.get("/").status_code == 200 and "text/html" in api.client.get("/").headers["content-type"]


# --------------------------------------------------------------------------- mesh uploads


def test_the_mesh_upload_is_published_as_stl_or_obj_files(published):
    operation = published["paths"]["/api/v1/scenarios/{scenario_id}/meshes"]["post"]
    assert set(operation["requestBody"]["content"]) == {"model/stl", "model/obj"}
    assert {"413", "415", "422"} <= set(operation["responses"])
    assert [p["name"] for p in operation["parameters"]] == ["scenario_id"]


def test_a_png_sent_as_an_obj_is_a_documented_422(api):
    response = api.client.post("/api/v1/scenarios/1/meshes", headers={**api.admin, "Content-Type": "model/obj"}, content=PNG)
    assert response.status_code == 422 and response.json()["detail"].startswith("mesh: "), response.text
    as_image = api.client.post("/api/v1/scenarios/1/meshes", headers={**api.admin, "Content-Type": "image/png"}, content=PNG)
    assert as_image.status_code == 415, as_image.text


def test_meshes_upload_by_media_type_and_the_first_api_still_works(api):
    obj = b"v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nf 1 2 3\n"
    by_type = api.client.post("/api/v1/scenarios/1/meshes", headers={**api.admin, "Content-Type": "model/obj"}, content=obj)
    assert by_type.status_code == 201 and by_type.json()["file_type"] == "obj", by_type.text
    legacy = api.client.post(
        "/api/v1/scenarios/1/meshes",
        params={"file_type": "obj"},
        headers={**api.admin, "Content-Type": "application/octet-stream"},
        content=obj,
    )
    assert legacy.status_code == 201, legacy.text
    contradicting = api.client.post(
        "/api/v1/scenarios/1/meshes", params={"file_type": "stl"}, headers={**api.admin, "Content-Type": "model/obj"}, content=obj
    )
    assert contradicting.status_code == 415


# --------------------------------------------------------------------------- scenario documents


def document_validator(published: dict) -> jsonschema_rs.Validator:
    return jsonschema_rs.validator_for({"$ref": "#/components/schemas/ScenarioDocument", "components": published["components"]})


def test_scenario_documents_are_published_as_the_scenario_models(published):
    schemas = published["components"]["schemas"]
    assert schemas["ScenarioCreate"]["properties"]["document"]["$ref"] == "#/components/schemas/ScenarioDocument"
    assert schemas["ScenarioPublic"]["properties"]["document"]["$ref"] == "#/components/schemas/ScenarioDocument"
    assert {"Scenario", "PickupScenario", "Finger", "Squeeze", "Adversary"} <= set(schemas)
    assert "base_dir" not in schemas["PickupScenario"]["properties"]
    validator = document_validator(published)
    for path in sorted(Path(EXAMPLES).glob("*.json")):
        assert validator.is_valid(json.loads(path.read_text())), path.name


@pytest.mark.parametrize(
    "path, value",
    [
        ("fingers.F1", {"node": 3, "point": [0.0, 0.0]}),  # exactly one placement
        ("fingers.F1", {"tip_radius": 0.02}),
        ("squeeze", {"kind": "given", "F1": [0, 0], "F2": [0.0, -0.0]}),  # a given squeeze that moves nothing
        ("squeeze", {"kind": "stable"}),  # no depth
        ("adversary", {"translation": [0.0, 0.0]}),
        ("adversary", {"translation": [0.01, 0], "kind": "arbitrary"}),  # arbitrary needs f2_direction
        ("analysis", "fixed_contacts"),  # fixed contacts take no squeeze
        ("object.shape", "sphere"),
        ("material.E", True),
    ],
)
def test_the_published_schema_refuses_what_the_server_refuses(api, published, path, value):
    document = with_value(EXAMPLE, path, value)
    assert not document_validator(published).is_valid(document)
    response = api.client.post("/api/v1/scenarios", headers=api.admin, json={"name": "refused", "document": document})
    assert response.status_code == 422, response.text


@pytest.mark.parametrize(
    "path, value",
    [
        ("fingers.F1", {"node": 3, "point": None}),
        ("squeeze", {"kind": "given", "F1": [0, 0], "F2": [0, 0.001], "depth": None}),
        ("adversary", {"translation": [0.0, -0.01], "kind": "arbitrary", "f2_direction": [1, 0]}),
        ("solver", {"max_events": 10}),
    ],
)
def test_the_published_schema_accepts_what_the_server_accepts(api, published, path, value):
    document = with_value(EXAMPLE, path, value)
    assert document_validator(published).is_valid(document)
    name = f"accepted-{abs(hash(json.dumps(document))) % 10**8}"
    response = api.client.post("/api/v1/scenarios", headers=api.admin, json={"name": name, "document": document})
    assert response.status_code == 201, response.text


def test_a_route_that_needs_no_token_publishes_optional_security(published):
    for path, item in published["paths"].items():
        for method, operation in item.items():
            security = operation.get("security")
            if security is not None and path.endswith("/stop") and method == "post":
                assert {} in security, (method, path, security)
