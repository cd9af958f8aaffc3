"""Authentication: first-start admin, forced password change, Argon2id, tokens, rate limit, timing."""

from __future__ import annotations

import time

from sqlalchemy import select, update

from app.server.models import User
from tests.server.console import ADMIN_PASSWORD, USER_PASSWORD, console, fast_settings, wait_for


def test_first_start_creates_admin_once_and_forces_a_password_change(tmp_path):
    settings = fast_settings(tmp_path / "data")
    with console(settings) as running:
        assert sum("one-time password" in a for a in running.announcements) == 1
        me = running.client.get("/api/v1/auth/me", headers=running.admin).json()
        assert me["username"] == "admin" and me["role"] == "admin" and not me["must_change_password"]
    from fastapi.testclient import TestClient

    from app.server.main import create_app

    again: list[str] = []
    with TestClient(create_app(settings, announce=again.append)) as client:
        assert not any("one-time password" in a for a in again)
        assert client.post("/api/v1/auth/token", json={"username": "admin", "password": ADMIN_PASSWORD}).status_code == 200


def test_forced_password_change_blocks_everything_but_me_password_and_stop(app_console):
    client = app_console.client
    client.post("/api/v1/users", headers=app_console.admin, json={"username": "newbie", "password": USER_PASSWORD, "role": "operator"})
    headers = app_console.login("newbie", USER_PASSWORD)
    assert client.get("/api/v1/scenarios", headers=headers).status_code == 403
    assert client.get("/api/v1/auth/me", headers=headers).json()["must_change_password"] is True
    assert client.post("/api/v1/stop", headers=headers).status_code == 200
    wrong = client.post("/api/v1/auth/password", headers=headers, json={"current_password": "nope", "new_password": "a-new-password-1"})
    assert wrong.status_code == 403
    short = client.post("/api/v1/auth/password", headers=headers, json={"current_password": USER_PASSWORD, "new_password": "short"})
    assert short.status_code == 422 and "new_password" in short.json()["detail"]
    assert client.post("/api/v1/auth/password", headers=headers,
                       json={"current_password": USER_PASSWORD, "new_password": "a-new-password-1"}).status_code == 204
    assert client.get("/api/v1/scenarios", headers=headers).status_code == 200


def test_passwords_are_argon2id_at_or_above_owasp_minimums(app_console):
    with app_console.client.app.state.services.database.read_sessions() as session:
        hashes = list(session.scalars(select(User.password_hash)))
    assert hashes
    for stored in hashes:
        assert stored.startswith("$argon2id$")
        params = dict(part.split("=") for part in stored.split("$")[3].split(","))
        assert int(params["m"]) >= 19456 and int(params["t"]) >= 2 and int(params["p"]) >= 1
        assert ADMIN_PASSWORD not in stored


def test_tokens_are_opaque_expire_and_are_revoked_by_logout(tmp_path):
    with console(fast_settings(tmp_path / "data", token_ttl_s=1.0)) as running:
        client = running.client
        token = running.admin["Authorization"].split()[1]
        assert token.count(".") == 0 and len(token) >= 40  # not a JWT
        with client.app.state.services.database.read_sessions() as session:
            from app.server.models import Token

            assert token not in {t.token_sha256 for t in session.scalars(select(Token))}
        fresh = running.login("admin", ADMIN_PASSWORD)
        assert client.post("/api/v1/auth/logout", headers=fresh).status_code == 204
        assert client.get("/api/v1/auth/me", headers=fresh).status_code == 401
        wait_for(lambda: client.get("/api/v1/auth/me", headers=running.admin).status_code == 401, 3.0, what="token expiry")
        assert client.get("/api/v1/auth/me", headers={"Authorization": "Bearer not-a-token"}).status_code == 401
        assert client.get("/api/v1/auth/me", headers={"Authorization": "Basic abc"}).status_code == 401


def test_six_failed_logins_in_a_minute_get_429_and_are_audited(tmp_path):
    with console(fast_settings(tmp_path / "data", login_attempts_per_minute=5)) as running:
        client = running.client
        codes = [client.post("/api/v1/auth/token", json={"username": "admin", "password": f"wrong-{i}"}).status_code for i in range(6)]
        assert codes == [401] * 5 + [429]
        assert client.post("/api/v1/auth/token", json={"username": "admin", "password": ADMIN_PASSWORD}).status_code == 429
        logins = running.audit("login")
        assert sum(1 for a in logins if a["outcome"] == "refused") == 7


def test_unknown_and_known_user_take_the_same_time(app_console):
    client = app_console.client
    times: dict[str, list[float]] = {"admin": [], "nobody-at-all": []}
    for i in range(15):  # interleaved, so that drift in machine load biases neither side
        for username in times:
            started = time.perf_counter()
            assert client.post("/api/v1/auth/token", json={"username": username, "password": f"wrong-{i}"}).status_code == 401
            times[username].append(time.perf_counter() - started)
    # Load from other processes only ever adds time, so the fastest of each is its own cost.
    known, unknown = min(times["admin"]), min(times["nobody-at-all"])
    assert abs(unknown - known) <= 0.2 * known, (known, unknown)


def test_role_changes_and_disabling_take_effect_at_the_next_request_despite_the_token_cache(app_console):
    client = app_console.client
    planner = app_console.user("planner")
    scenario = app_console.scenario_id("resist_convex")
    assert app_console.start_run(scenario, headers=planner).status_code == 202  # cached now
    planner_id = client.get("/api/v1/auth/me", headers=planner).json()["id"]
    assert client.patch(f"/api/v1/users/{planner_id}", headers=app_console.admin, json={"role": "viewer"}).status_code == 200
    assert app_console.start_run(scenario, headers=planner).status_code == 403
    assert client.patch(f"/api/v1/users/{planner_id}", headers=app_console.admin, json={"disabled": True}).status_code == 200
    assert client.get("/api/v1/scenarios", headers=planner).status_code == 401


def test_a_change_made_by_another_process_is_seen_within_the_cache_lifetime(tmp_path):
    """Another server on the same database bypasses this process' invalidation: the TTL bounds it."""
    with console(fast_settings(tmp_path / "data", token_cache_ttl_s=0.5)) as running:
        viewer = running.user("viewer")
        assert running.client.get("/api/v1/scenarios", headers=viewer).status_code == 200
        with running.client.app.state.services.database.write_sessions.begin() as session:
            session.execute(update(User).where(User.role == "viewer").values(disabled=True))
        changed = time.monotonic()
        wait_for(lambda: running.client.get("/api/v1/scenarios", headers=viewer).status_code == 401, 3.0, what="the cached user to expire")
        assert time.monotonic() - changed <= 0.5 + 0.3
