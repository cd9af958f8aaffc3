"""Authentication: first-start admin, forced password change, Argon2id, tokens, rate limit, timing, token revocation
and usernames unique after folding (migration 0003 included)."""

from __future__ import annotations

import argparse
import io
import random
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
from sqlalchemy import func, inspect, select, text, update
from sqlalchemy.exc import IntegrityError

from app.server import migrate
from app.server.db import open_database
from app.server.models import Token, User, username_key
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
    changed = client.post(
        "/api/v1/auth/password", headers=headers, json={"current_password": USER_PASSWORD, "new_password": "a-new-password-1"}
    )
    assert changed.status_code == 200 and changed.json()["user"]["must_change_password"] is False
    assert client.get("/api/v1/scenarios", headers=headers).status_code == 401  # every token of the user was revoked
    fresh = {"Authorization": f"Bearer {changed.json()['access_token']}"}
    assert client.get("/api/v1/scenarios", headers=fresh).status_code == 200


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
        refused = [a["detail"]["reason"] for a in running.audit("login") if a["outcome"] == "refused"]
        # Five failures, and the first refusal of the window: a stream of refusals is not a stream of writes.
        assert sorted(refused) == ["too many failed logins for this username"] + ["wrong username or password"] * 5


@pytest.fixture
def unlimited_console(tmp_path):  # type: ignore[no-untyped-def]
    """Failed logins limited neither per address nor by the hash cap (concurrency and timing tests)."""
    settings = fast_settings(tmp_path / "data", login_attempts_per_address_per_minute=10_000, password_hash_max_pending=64)
    with console(settings) as running:
        yield running


def test_unknown_and_known_user_take_the_same_time(unlimited_console):
    client = unlimited_console.client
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
    planner = app_console.user("planner", username="planner-1")
    scenario = app_console.scenario_id("resist_convex")
    assert app_console.start_run(scenario, headers=planner).status_code == 202  # cached now
    planner_id = client.get("/api/v1/auth/me", headers=planner).json()["id"]
    assert client.patch(f"/api/v1/users/{planner_id}", headers=app_console.admin, json={"role": "viewer"}).status_code == 200
    assert app_console.start_run(scenario, headers=planner).status_code == 401  # the role change revoked the token
    as_viewer = app_console.login("planner-1", USER_PASSWORD + "-2")
    assert app_console.start_run(scenario, headers=as_viewer).status_code == 403
    assert client.patch(f"/api/v1/users/{planner_id}", headers=app_console.admin, json={"disabled": True}).status_code == 200
    assert client.get("/api/v1/scenarios", headers=as_viewer).status_code == 401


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


# -- token revocation and usernames ---------------------------------------------------------------------------------

CHANGED_PASSWORD = USER_PASSWORD + "-2"  # what Console.user changes a new user's password to


def me_status(client, headers: dict[str, str]) -> int:  # type: ignore[no-untyped-def]
    return client.get("/api/v1/auth/me", headers=headers).status_code


def live_tokens(running, user_id: int) -> int:  # type: ignore[no-untyped-def]
    with running.client.app.state.services.database.read_sessions() as session:
        return session.scalar(select(func.count()).select_from(Token).where(Token.user_id == user_id, Token.revoked_at.is_(None)))


def test_a_password_change_revokes_every_token_of_the_user_and_returns_the_new_one(app_console):
    client = app_console.client
    app_console.user("operator", username="olga")
    first, second, third = (app_console.login("olga", CHANGED_PASSWORD) for _ in range(3))
    bystander = app_console.user("viewer", username="vera")
    assert all(me_status(client, headers) == 200 for headers in (first, second, third))  # in the token cache now
    changed = client.post(
        "/api/v1/auth/password", headers=first, json={"current_password": CHANGED_PASSWORD, "new_password": "olgas-third-password"}
    )
    assert changed.status_code == 200
    assert [me_status(client, headers) for headers in (first, second, third)] == [401, 401, 401]
    assert me_status(client, {"Authorization": f"Bearer {changed.json()['access_token']}"}) == 200
    assert me_status(client, bystander) == 200
    assert client.post("/api/v1/auth/token", json={"username": "olga", "password": CHANGED_PASSWORD}).status_code == 401
    app_console.login("olga", "olgas-third-password")
    change = [a for a in app_console.audit("password.change") if a["actor_name"] == "olga" and a["outcome"] == "ok"][0]  # newest
    assert change["detail"]["revoked_tokens"] == 4  # the user's own first token, and the three logins


def test_disabling_then_re_enabling_a_user_revives_no_token(app_console):
    client = app_console.client
    headers = app_console.user("planner", username="paul")
    paul = client.get("/api/v1/auth/me", headers=headers).json()["id"]
    assert client.patch(f"/api/v1/users/{paul}", headers=app_console.admin, json={"disabled": True}).status_code == 200
    assert me_status(client, headers) == 401 and live_tokens(app_console, paul) == 0
    assert client.post("/api/v1/auth/token", json={"username": "paul", "password": CHANGED_PASSWORD}).status_code == 401
    assert client.patch(f"/api/v1/users/{paul}", headers=app_console.admin, json={"disabled": False}).status_code == 200
    assert me_status(client, headers) == 401
    assert me_status(client, app_console.login("paul", CHANGED_PASSWORD)) == 200 and live_tokens(app_console, paul) == 1
    unchanged = client.patch(f"/api/v1/users/{paul}", headers=app_console.admin, json={"role": "planner", "disabled": False})
    assert unchanged.status_code == 200 and live_tokens(app_console, paul) == 1  # nothing changed, nothing revoked


def test_requests_racing_a_role_change_or_disable_are_refused_once_it_has_answered(app_console):
    """Clients keep using a token while an admin changes the user: no request begun after the change's answer gets through."""
    client = app_console.client
    app_console.user("planner", username="rita")
    rita = next(u["id"] for u in client.get("/api/v1/users", headers=app_console.admin).json() if u["username"] == "rita")
    for round_number, change in enumerate([{"role": "viewer"}, {"role": "planner"}, {"disabled": True}] * 3):
        headers = app_console.login("rita", CHANGED_PASSWORD)
        assert me_status(client, headers) == 200
        hammering = threading.Event()
        hammering.set()
        seen: list[tuple[float, int]] = []

        def hammer() -> None:
            while hammering.is_set():
                started = time.monotonic()
                seen.append((started, me_status(client, headers)))
                time.sleep(random.uniform(0.0, 0.005))

        with ThreadPoolExecutor(6) as threads:
            for _ in range(6):
                threads.submit(hammer)
            time.sleep(random.uniform(0.0, 0.05))
            assert client.patch(f"/api/v1/users/{rita}", headers=app_console.admin, json=change).status_code == 200
            answered = time.monotonic()
            time.sleep(0.1)
            hammering.clear()
        after = [code for started, code in seen if started > answered]
        assert after and set(after) == {401}, (round_number, change)
        if change.get("disabled"):
            assert client.patch(f"/api/v1/users/{rita}", headers=app_console.admin, json={"disabled": False}).status_code == 200
            assert me_status(client, headers) == 401, round_number  # re-enabling revived nothing


def test_a_login_racing_a_password_change_gets_no_token_that_outlives_the_change(unlimited_console, monkeypatch):
    """Logins with the old password overlap the change; token issue is delayed at random to widen the window."""
    from app.server.services import auth

    issue_token = auth._issue_token

    def delayed_issue(*args):  # type: ignore[no-untyped-def]
        time.sleep(random.uniform(0.0, 0.3))
        return issue_token(*args)

    monkeypatch.setattr(auth, "_issue_token", delayed_issue)
    client = unlimited_console.client
    unlimited_console.user("viewer", username="lena")
    password = CHANGED_PASSWORD
    for round_number in range(6):
        changer = unlimited_console.login("lena", password)
        new_password = f"lenas-password-{round_number}"

        def attempt(i: int):  # type: ignore[no-untyped-def]
            if i == 0:
                return client.post(
                    "/api/v1/auth/password", headers=changer, json={"current_password": password, "new_password": new_password}
                )
            return client.post("/api/v1/auth/token", json={"username": "lena", "password": password})

        with ThreadPoolExecutor(6) as threads:
            responses = list(threads.map(lambda i: (time.sleep(random.uniform(0.0, 0.1)), attempt(i))[1], range(6)))
        assert responses[0].status_code == 200, responses[0].text
        logins = responses[1:]
        assert {r.status_code for r in logins} <= {200, 401}
        outlived = [
            r for r in logins if r.status_code == 200 and me_status(client, {"Authorization": f"Bearer {r.json()['access_token']}"}) != 401
        ]
        assert not outlived, round_number
        assert me_status(client, changer) == 401  # the change revoked the token that made it, too
        assert me_status(client, {"Authorization": f"Bearer {responses[0].json()['access_token']}"}) == 200
        password = new_password


def test_usernames_are_unique_after_case_and_width_folding_and_any_spelling_logs_in(app_console):
    client = app_console.client
    for taken in ("ADMIN", "Admin"):
        response = client.post(
            "/api/v1/users", headers=app_console.admin, json={"username": taken, "password": USER_PASSWORD, "role": "viewer"}
        )
        assert response.status_code == 409 and response.json()["detail"].startswith("username:"), response.text
    fullwidth = client.post(
        "/api/v1/users", headers=app_console.admin, json={"username": "ａｄｍｉｎ", "password": USER_PASSWORD, "role": "viewer"}
    )
    assert fullwidth.status_code == 422 and "username" in fullwidth.json()["detail"]
    app_console.user("viewer", username="Carol")
    assert (
        client.post(
            "/api/v1/users", headers=app_console.admin, json={"username": "CAROL", "password": USER_PASSWORD, "role": "viewer"}
        ).status_code
        == 409
    )
    carol = {
        client.get("/api/v1/auth/me", headers=app_console.login(spelling, CHANGED_PASSWORD)).json()["username"]
        for spelling in ("Carol", "carol", "CAROL", "ｃａｒｏｌ", "Ｃarol")
    }
    assert carol == {"Carol"}
    assert client.get("/api/v1/auth/me", headers=app_console.login("ＡＤＭＩＮ", ADMIN_PASSWORD)).json()["username"] == "admin"


def test_username_key_folds_case_compatibility_forms_and_is_stable():
    assert {username_key(name) for name in ("admin", "ADMIN", "ａｄｍｉｎ", "ＡＤＭＩＮ", "Admin")} == {"admin"}
    assert username_key("Straße") == username_key("STRASSE") and username_key("ﬁle") == username_key("FILE")
    assert username_key("\u212a") == "k"  # KELVIN SIGN
    for code_point in range(0x110000):
        if 0xD800 <= code_point <= 0xDFFF:
            continue
        key = username_key(chr(code_point))
        assert username_key(key) == key, hex(code_point)


def test_user_add_refuses_a_username_that_folds_to_an_existing_one(tmp_path, monkeypatch, capsys):
    from app.server.cli import run_user_add

    def add(username: str) -> int:
        monkeypatch.setattr(sys, "stdin", io.StringIO(USER_PASSWORD + "\n"))
        return run_user_add(
            argparse.Namespace(data=tmp_path / "data", database_url=None, username=username, role="viewer", password_stdin=True)
        )

    assert add("chief") == 0
    capsys.readouterr()
    assert add("CHIEF") == 1 and "exists" in capsys.readouterr().err


def test_migration_0003_keys_existing_users_and_shuts_out_those_that_collide(tmp_path):
    path = tmp_path / "store.sqlite3"
    database = open_database(f"sqlite:///{path}")
    try:
        migrate.upgrade(database, "0002")
        with database.write_engine.begin() as connection:
            for username in ("admin", "ADMIN", "ａｄｍｉｎ", "bob"):
                connection.execute(
                    text(
                        "INSERT INTO users (username, password_hash, role, must_change_password, disabled, created_at) "
                        "VALUES (:name, 'x', 'admin', 0, 0, '2026-12-01 00:00:00')"
                    ),
                    {"name": username},
                )
            for digest, user_id in (("a" * 64, 1), ("b" * 64, 2), ("c" * 64, 3)):
                connection.execute(
                    text(
                        "INSERT INTO tokens (token_sha256, user_id, created_at, expires_at) "
                        "VALUES (:digest, :user_id, '2026-12-01 00:00:00', '2999-01-01 00:00:00')"
                    ),
                    {"digest": digest, "user_id": user_id},
                )
        for _ in range(2):  # upgrade, downgrade, upgrade again: the same outcome, no row lost
            migrate.upgrade(database, "0003")
            with database.read_engine.connect() as connection:
                users = connection.execute(text("SELECT username, username_key, disabled FROM users ORDER BY id")).all()
                live = connection.execute(text("SELECT user_id FROM tokens WHERE revoked_at IS NULL ORDER BY user_id")).scalars().all()
            assert users == [("admin", "admin", 0), ("ADMIN", None, 1), ("ａｄｍｉｎ", None, 1), ("bob", "bob", 0)]
            assert live == [1]
            with pytest.raises(IntegrityError), database.write_sessions.begin() as session:
                session.add(User(username="Bob", password_hash="x", role="viewer"))
            migrate.downgrade(database, "0002")
            with database.read_engine.connect() as connection:
                assert "username_key" not in {column["name"] for column in inspect(connection).get_columns("users")}
                assert connection.execute(text("SELECT count(*) FROM users")).scalar() == 4
                assert connection.execute(text("SELECT count(*) FROM tokens")).scalar() == 3
    finally:
        database.dispose()
