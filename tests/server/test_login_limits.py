"""Failed-login limits under concurrency, and Argon2 on its own bounded pool.

The Argon2 checks are counted (and delayed, or held, where a race needs a wider window) by wrapping
the hasher's ``verify``: what counts is how many hashes were actually checked, not the status codes.
"""

from __future__ import annotations

import asyncio
import random
import threading
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import pytest
from anyio import to_thread
from fastapi.testclient import TestClient

from app.server.ratelimit import LoginAttempt, LoginLimits, LoginRefused, SlidingWindowLimiter
from app.server.security import PasswordHashingBusy, make_passwords
from tests.server.console import ADMIN_PASSWORD, USER_PASSWORD, Console, console, fast_settings, wait_for

TOKEN_URL = "/api/v1/auth/token"


class CountingVerify:
    """Stands in for the hasher's ``verify``: counts the checks; each may first sleep or wait for ``gate``."""

    def __init__(self, real_verify, delay_s: tuple[float, float] = (0.0, 0.0), gate: threading.Event | None = None) -> None:  # type: ignore[no-untyped-def]
        self.real_verify = real_verify
        self.delay_s = delay_s
        self.gate = gate
        self.checks = 0
        self.threads: set[str] = set()  # the pools the checks ran on, by thread name prefix
        self._lock = threading.Lock()

    def __call__(self, password: str, password_hash: str) -> bool:
        with self._lock:
            self.checks += 1
            self.threads.add(threading.current_thread().name.split("_")[0])
        time.sleep(random.uniform(*self.delay_s))
        if self.gate is not None:
            self.gate.wait(30.0)
        return self.real_verify(password, password_hash)


def count_verifications(running: Console, monkeypatch, **behaviour) -> CountingVerify:  # type: ignore[no-untyped-def]
    hasher = running.client.app.state.services.passwords.hasher
    counting = CountingVerify(hasher.verify, **behaviour)
    monkeypatch.setattr(hasher, "verify", counting)
    return counting


def from_address(running: Console, address: str) -> TestClient:
    """A client of the same running app (same event loop) whose requests come from ``address``."""
    other = TestClient(running.client.app, client=(address, 40000))
    other.portal = running.client.portal
    return other


def concurrently(count: int, attempt, max_start_delay_s: float = 0.01) -> list:  # type: ignore[no-untyped-def]
    """``attempt(i)`` for i in range(count), all at once from their own threads, each after a random delay."""

    def delayed(i: int):  # type: ignore[no-untyped-def]
        time.sleep(random.uniform(0.0, max_start_delay_s))
        return attempt(i)

    with ThreadPoolExecutor(count) as threads:
        return list(threads.map(delayed, range(count)))


@pytest.fixture
def limited(tmp_path) -> Iterator[Console]:
    """5 failed logins a minute per username, the address limit and the hash cap out of the way."""
    settings = fast_settings(
        tmp_path / "data", login_attempts_per_minute=5, login_attempts_per_address_per_minute=10_000, password_hash_max_pending=64
    )
    with console(settings) as running:
        yield running


def test_thirty_concurrent_wrong_passwords_for_one_user_check_five_hashes_and_refuse_the_rest(limited, monkeypatch):
    for round_number in range(5):  # a fresh user per round: each round starts with an empty window
        username = f"target-{round_number}"
        created = limited.client.post(
            "/api/v1/users", headers=limited.admin, json={"username": username, "password": USER_PASSWORD, "role": "viewer"}
        )
        assert created.status_code == 201, created.text
        counting = count_verifications(limited, monkeypatch, delay_s=(0.0, 0.03))
        responses = concurrently(30, lambda i: limited.client.post(TOKEN_URL, json={"username": username, "password": f"wrong-{i}"}))
        assert counting.checks == 5, (round_number, counting.checks)
        assert Counter(r.status_code for r in responses) == {401: 5, 429: 25}, round_number
        assert all(int(r.headers["Retry-After"]) >= 1 for r in responses if r.status_code == 429)
        right = limited.client.post(TOKEN_URL, json={"username": username, "password": USER_PASSWORD})
        assert right.status_code == 429 and counting.checks == 5  # the limit holds for the window, unchecked
        monkeypatch.undo()
    assert limited.client.post(TOKEN_URL, json={"username": "admin", "password": ADMIN_PASSWORD}).status_code == 200


def test_every_spelling_of_a_username_shares_its_limit(limited, monkeypatch):
    counting = count_verifications(limited, monkeypatch)
    spellings = ["admin", "Admin", "ADMIN", "ａｄｍｉｎ", "ＡＤＭＩＮ", "aDmIn"]
    codes = [limited.client.post(TOKEN_URL, json={"username": name, "password": "wrong"}).status_code for name in spellings]
    assert codes == [401] * 5 + [429] and counting.checks == 5


def test_random_usernames_from_one_address_are_limited_per_address(tmp_path, monkeypatch):
    settings = fast_settings(
        tmp_path / "data", login_attempts_per_minute=1000, login_attempts_per_address_per_minute=5, password_hash_max_pending=64
    )
    with console(settings) as running:
        counting = count_verifications(running, monkeypatch, delay_s=(0.0, 0.03))
        for round_number in range(3):  # each round from an address of its own, so each starts with an empty window
            attacker = from_address(running, f"192.0.2.{round_number + 1}")
            checks_before = counting.checks
            responses = concurrently(24, lambda i: attacker.post(TOKEN_URL, json={"username": f"guess-{random.random()}", "password": "x"}))
            assert counting.checks - checks_before == 5, round_number
            assert Counter(r.status_code for r in responses) == {401: 5, 429: 19}, round_number
            assert {r.json()["detail"].split(";")[0] for r in responses if r.status_code == 429} == {
                "too many failed logins for this address"
            }
        bystander = from_address(running, "198.51.100.7")
        assert bystander.post(TOKEN_URL, json={"username": "admin", "password": ADMIN_PASSWORD}).status_code == 200
        refused = [a for a in running.audit("login") if a["detail"].get("reason") == "too many failed logins for this address"]
        assert len(refused) == 3  # one audit row per limited address and window, not one per refusal


def test_successful_logins_count_against_no_limit(tmp_path):
    settings = fast_settings(tmp_path / "data", login_attempts_per_minute=3, login_attempts_per_address_per_minute=3)
    with console(settings) as running:
        for _ in range(8):
            running.login("admin", ADMIN_PASSWORD)
        codes = [running.client.post(TOKEN_URL, json={"username": "admin", "password": "wrong"}).status_code for _ in range(4)]
        assert codes == [401, 401, 401, 429]


def test_beyond_the_hash_cap_logins_get_429_at_once_without_hashing(tmp_path, monkeypatch):
    settings = fast_settings(
        tmp_path / "data",
        login_attempts_per_minute=1000,
        login_attempts_per_address_per_minute=10_000,
        password_hash_workers=1,
        password_hash_max_pending=2,
    )
    with console(settings) as running:
        gate = threading.Event()
        counting = count_verifications(running, monkeypatch, gate=gate)
        services = running.client.app.state.services
        with ThreadPoolExecutor(2) as held:
            checked = [held.submit(running.client.post, TOKEN_URL, json={"username": f"held-{i}", "password": "x"}) for i in range(2)]
            wait_for(lambda: services.passwords.pending == 2, 10.0, what="two hashes on the pool")
            started = time.monotonic()
            refused = concurrently(10, lambda i: running.client.post(TOKEN_URL, json={"username": f"flood-{i}", "password": "x"}))
            refused_within_s = time.monotonic() - started
            create = running.client.post(
                "/api/v1/users", headers=running.admin, json={"username": "while-busy", "password": USER_PASSWORD, "role": "viewer"}
            )
            change = running.client.post(
                "/api/v1/auth/password",
                headers=running.admin,
                json={"current_password": ADMIN_PASSWORD, "new_password": ADMIN_PASSWORD + "-x"},
            )
            assert not any(future.done() for future in checked)  # answered while both hashes were still held
            gate.set()
            assert [future.result().status_code for future in checked] == [401, 401]
        assert [r.status_code for r in refused] == [429] * 10 and refused_within_s < 5.0
        assert all(r.headers["Retry-After"] == "1" for r in refused)
        assert create.status_code == 429 and change.status_code == 429 and "Retry-After" in create.headers
        assert counting.checks == 2  # the two held logins; nothing refused was hashed
        assert services.passwords.pending == 0
        assert running.client.post(TOKEN_URL, json={"username": "admin", "password": ADMIN_PASSWORD}).status_code == 200


def test_a_login_flood_hashes_on_its_own_pool_and_leaves_the_shared_thread_pool_free(tmp_path, monkeypatch):
    """60 clients post logins with random usernames; each Argon2 check is held 0.3 s longer than it costs.

    Hashed in Starlette's shared thread pool (as before), 40 of them filled it and every sync route
    waited behind them. Here the checks run on the password pool only, and the shared pool's
    threads in use are sampled throughout the flood.
    """
    settings = fast_settings(
        tmp_path / "data", login_attempts_per_minute=1000, login_attempts_per_address_per_minute=10_000, password_hash_max_pending=8
    )
    with console(settings) as running:
        counting = count_verifications(running, monkeypatch, delay_s=(0.3, 0.3))
        portal = running.client.portal
        shared_pool = portal.call(to_thread.current_default_thread_limiter)
        flooding = threading.Event()
        flooding.set()
        statuses: list[int] = []

        def flood(i: int) -> None:
            while flooding.is_set():
                statuses.append(running.client.post(TOKEN_URL, json={"username": f"flood-{random.random()}", "password": "x"}).status_code)
                time.sleep(random.uniform(0.0, 0.05))

        with ThreadPoolExecutor(60) as clients:
            for i in range(60):
                clients.submit(flood, i)
            threads_in_use = []
            for _ in range(100):
                threads_in_use.append(portal.call(lambda: shared_pool.borrowed_tokens))
                time.sleep(0.02)
            users_route = running.client.get("/api/v1/users", headers=running.admin)
            flooding.clear()
        assert users_route.status_code == 200
        assert set(statuses) <= {401, 429} and 429 in statuses and counting.checks >= 3
        assert counting.threads == {"argon2"}, counting.threads
        assert max(threads_in_use) <= 4, threads_in_use  # the audit rows of failed logins, one at a time


# -- the pieces on their own ---------------------------------------------------------------------------------------


def test_concurrent_reservations_of_one_key_take_exactly_the_limit():
    for _ in range(20):
        limiter = SlidingWindowLimiter(limit=5, window_s=60.0)
        barrier = threading.Barrier(32)

        def reserve(_: int) -> float | None:
            barrier.wait()
            return limiter.reserve("alice")

        with ThreadPoolExecutor(32) as threads:
            taken = [stamp for stamp in threads.map(reserve, range(32)) if stamp is not None]
        assert len(taken) == 5


def test_a_released_slot_is_free_again_and_old_slots_leave_the_window(monkeypatch):
    now = [1000.0]
    monkeypatch.setattr(time, "monotonic", lambda: now[0])
    limiter = SlidingWindowLimiter(limit=2, window_s=60.0)
    first, second = limiter.reserve("k"), limiter.reserve("k")
    assert first is not None and second is not None and limiter.reserve("k") is None
    assert limiter.retry_after_s("k") == 60.0
    limiter.release("k", second)
    assert limiter.reserve("k") is not None and limiter.reserve("k") is None
    now[0] += 59.5
    assert limiter.retry_after_s("k") == pytest.approx(0.5) and limiter.reserve("k") is None
    now[0] += 0.5
    assert limiter.retry_after_s("k") == 0.0 and limiter.reserve("k") is not None


def test_a_full_key_table_refuses_new_keys_until_old_ones_expire(monkeypatch):
    now = [1000.0]
    monkeypatch.setattr(time, "monotonic", lambda: now[0])
    limiter = SlidingWindowLimiter(limit=5, window_s=60.0, max_keys=3)
    assert all(limiter.reserve(key) is not None for key in "abc")
    assert limiter.reserve("d") is None and limiter.reserve("a") is not None
    now[0] += 60.0
    assert limiter.reserve("d") is not None


def test_a_refused_login_holds_no_slot_and_only_its_first_refusal_is_audited():
    limits = LoginLimits(per_username=1, per_address=10, window_s=60.0)
    attempt = limits.reserve("alice", "192.0.2.1")
    assert isinstance(attempt, LoginAttempt)
    refused = [limits.reserve("alice", "192.0.2.1") for _ in range(3)]
    assert all(isinstance(r, LoginRefused) and r.scope == "username" for r in refused)
    assert [r.audit for r in refused] == [True, False, False]
    # Refused by the username, the attempts gave their address slots back: 9 more are free.
    assert all(isinstance(limits.reserve(f"user-{i}", "192.0.2.1"), LoginAttempt) for i in range(9))
    assert isinstance(limits.reserve("bob", "192.0.2.1"), LoginRefused)
    attempt.give_back()
    assert isinstance(limits.reserve("alice", "192.0.2.2"), LoginAttempt)


def test_the_hash_cap_frees_a_slot_when_the_hash_ends_even_if_its_caller_gave_up(tmp_path):
    passwords = make_passwords(fast_settings(tmp_path, password_hash_workers=1, password_hash_max_pending=2))
    gate = threading.Event()
    real_verify = passwords.verify
    passwords.verify = lambda password, password_hash: gate.wait(30.0) and real_verify(password, password_hash)  # type: ignore[method-assign]

    async def scenario() -> None:
        first = asyncio.ensure_future(passwords.verify_in_pool("a", None))
        second = asyncio.ensure_future(passwords.verify_in_pool("b", None))
        await asyncio.sleep(0.05)
        assert passwords.pending == 2
        with pytest.raises(PasswordHashingBusy):
            await passwords.verify_in_pool("c", None)
        first.cancel()
        second.cancel()
        await asyncio.sleep(0.05)
        assert passwords.pending == 1  # the queued one was dropped; the running one still holds its slot
        gate.set()
        await asyncio.to_thread(wait_for, lambda: passwords.pending == 0, 10.0)
        assert await passwords.verify_in_pool("d", None) is False

    try:
        asyncio.run(scenario())
    finally:
        gate.set()
        passwords.close()
