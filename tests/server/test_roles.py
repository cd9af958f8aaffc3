"""Route × role matrix: every API route refuses anonymous callers (401) and lower roles (403)."""

from __future__ import annotations

import re

import pytest

from app.server.models import ROLES

# Minimum role per (method, path); "any" = every authenticated user. Every API route must be listed.
REQUIRED = {
    ("POST", "/api/v1/auth/logout"): "any",
    ("GET", "/api/v1/auth/me"): "any",
    ("POST", "/api/v1/auth/password"): "any",
    ("GET", "/api/v1/stop"): "viewer",
    ("POST", "/api/v1/stop/clear"): "operator",
    ("GET", "/api/v1/users"): "admin",
    ("POST", "/api/v1/users"): "admin",
    ("PATCH", "/api/v1/users/{user_id}"): "admin",
    ("GET", "/api/v1/scenarios"): "viewer",
    ("POST", "/api/v1/scenarios"): "planner",
    ("GET", "/api/v1/scenarios/{scenario_id}"): "viewer",
    ("PUT", "/api/v1/scenarios/{scenario_id}"): "planner",
    ("DELETE", "/api/v1/scenarios/{scenario_id}"): "planner",
    ("POST", "/api/v1/scenarios/{scenario_id}/meshes"): "planner",
    ("GET", "/api/v1/scenarios/{scenario_id}/meshes"): "viewer",
    ("GET", "/api/v1/runs"): "viewer",
    ("POST", "/api/v1/runs"): "planner",
    ("GET", "/api/v1/runs/{run_id}"): "viewer",
    ("GET", "/api/v1/runs/{run_id}/result"): "viewer",
    ("GET", "/api/v1/runs/{run_id}/frames"): "viewer",
    ("GET", "/api/v1/runs/{run_id}/frames/{k}"): "viewer",
    ("GET", "/api/v1/runs/{run_id}/scenario"): "viewer",
    ("POST", "/api/v1/runs/{run_id}/cancel"): "planner",
    ("GET", "/api/v1/runs/{run_id}/events"): "viewer",
    ("POST", "/api/v1/runs/{run_id}/view"): "viewer",
    ("POST", "/api/v1/runs/{run_id}/trajectories"): "planner",
    ("GET", "/api/v1/runs/{run_id}/trajectories"): "viewer",
    ("GET", "/api/v1/trajectories/{trajectory_id}"): "viewer",
    ("GET", "/api/v1/trajectories/{trajectory_id}/canonical"): "viewer",
    ("GET", "/api/v1/trajectories/{trajectory_id}/plan"): "viewer",
    ("GET", "/api/v1/trajectories/{trajectory_id}/dry-run"): "operator",
    ("GET", "/api/v1/rig"): "viewer",
    ("POST", "/api/v1/rig/hand/initialize"): "operator",
    ("GET", "/api/v1/rig/retract"): "operator",
    ("POST", "/api/v1/rig/retract"): "operator",
    ("GET", "/api/v1/rig/procedures/{procedure_id}"): "viewer",
    ("GET", "/api/v1/rig/procedures/{procedure_id}/events"): "viewer",
    ("POST", "/api/v1/approvals"): "operator",
    ("GET", "/api/v1/approvals"): "viewer",
    ("GET", "/api/v1/approvals/{approval_id}"): "viewer",
    ("POST", "/api/v1/approvals/{approval_id}/revoke"): "operator",
    ("POST", "/api/v1/executions"): "operator",
    ("GET", "/api/v1/executions"): "viewer",
    ("GET", "/api/v1/executions/{execution_id}"): "viewer",
    ("GET", "/api/v1/executions/{execution_id}/events"): "viewer",
    ("GET", "/api/v1/audit"): "operator",
    ("GET", "/api/v1/info"): "viewer",
}
# STOP is the safe direction: anyone who reaches the console may send it (audited with address and user).
PUBLIC = {("POST", "/api/v1/auth/token"), ("POST", "/api/v1/stop"), ("GET", "/api/v1/stop/lane")}


def api_routes(app) -> list[tuple[str, str]]:
    """Every operation of the OpenAPI schema (the routes the app serves under /api/v1)."""
    return [(method.upper(), path) for path, operations in app.openapi()["paths"].items() for method in operations]


def concrete(path: str) -> str:
    return re.sub(r"\{[a-z_]+\}", "1", path)


def test_every_route_has_a_required_role(app_console):
    routes = set(api_routes(app_console.client.app))
    assert routes - PUBLIC == set(REQUIRED), (routes - PUBLIC) ^ set(REQUIRED)


def test_anonymous_callers_get_401_everywhere(app_console):
    client = app_console.client
    for method, path in REQUIRED:
        for headers in ({}, {"Authorization": "Bearer expired-or-made-up"}):
            response = client.request(method, concrete(path), headers=headers, json={})
            assert response.status_code == 401, (method, path, response.status_code)


def test_lower_roles_get_403_and_the_required_role_gets_through(app_console):
    client = app_console.client
    headers = {role: app_console.user(role) for role in ROLES}
    before = len(app_console.audit("refused"))
    refusals = 0
    for (method, path), required in REQUIRED.items():
        if required == "any":
            continue
        rank = ROLES.index(required)
        for role in ROLES:
            response = client.request(
                method, concrete(path), headers=headers[role], json={}, params={"file_type": "stl"} if path.endswith("/meshes") else None
            )
            if ROLES.index(role) < rank:
                assert response.status_code == 403, (method, path, role, response.status_code)
                assert required in response.json()["detail"]
                refusals += 1
            else:
                assert response.status_code not in (401, 403), (method, path, role, response.status_code, response.text)
    assert len(app_console.audit("refused")) - before == refusals


@pytest.mark.parametrize("role", ROLES)
def test_stop_is_allowed_to_every_role_and_never_rate_limited(app_console, role):
    headers = app_console.user(role)
    codes = {app_console.client.post("/api/v1/stop", headers=headers).status_code for _ in range(25)}
    assert codes == {200}


def test_stop_is_accepted_without_a_token_and_audited_with_address_and_user(app_console):
    client = app_console.client
    for headers in ({}, {"Authorization": "Bearer made-up"}, app_console.admin):
        assert client.post("/api/v1/stop", headers=headers).status_code == 200
    stops = app_console.audit("stop")
    assert [s["actor_name"] for s in stops][:3] == ["admin", "anonymous", "anonymous"]
    assert all(s["client"] == "testclient" for s in stops)
