"""The token cache: one lookup per token however many requests miss at once, and no stale refill."""

from __future__ import annotations

import asyncio
from datetime import datetime, timedelta, timezone

import pytest

from app.server.principals import Principal, TokenCache

ALICE = Principal(
    id=7,
    username="alice",
    role="operator",
    disabled=False,
    must_change_password=False,
    created_at=datetime(2026, 1, 1, tzinfo=timezone.utc),
)
TOKEN_EXPIRY = datetime.now(timezone.utc) + timedelta(hours=1)


class CountingLookup:
    """A store lookup that blocks until released, and counts how often it ran."""

    def __init__(self, answers: list[tuple[Principal, datetime] | None | Exception]) -> None:
        self.answers = answers
        self.calls = 0
        self.release = asyncio.Event()

    async def __call__(self) -> tuple[Principal, datetime] | None:
        answer = self.answers[min(self.calls, len(self.answers) - 1)]
        self.calls += 1
        await self.release.wait()
        if isinstance(answer, Exception):
            raise answer
        return answer


def test_fifty_concurrent_misses_make_one_lookup_and_then_hit_the_cache():
    async def scenario() -> None:
        cache = TokenCache(ttl_s=60)
        lookup = CountingLookup([(ALICE, TOKEN_EXPIRY)])
        waiting = [asyncio.ensure_future(cache.resolve("digest", lookup)) for _ in range(50)]
        await asyncio.sleep(0)
        lookup.release.set()
        assert await asyncio.gather(*waiting) == [ALICE] * 50
        assert lookup.calls == 1
        assert await cache.resolve("digest", lookup) == ALICE and lookup.calls == 1
        assert await cache.resolve("other digest", lookup) == ALICE and lookup.calls == 2

    asyncio.run(scenario())


@pytest.mark.parametrize("forget", ["token", "user"])
def test_a_forget_during_a_lookup_keeps_the_old_answer_out_and_later_requests_look_again(forget):
    """Logout while a lookup that began before it is in flight: requests after the logout must not join it."""

    async def scenario() -> None:
        cache = TokenCache(ttl_s=60)
        before_logout = CountingLookup([(ALICE, TOKEN_EXPIRY)])
        first = asyncio.ensure_future(cache.resolve("digest", before_logout))
        await asyncio.sleep(0)
        cache.forget_token("digest") if forget == "token" else cache.forget_user(ALICE.id)
        after_logout = CountingLookup([None])
        after_logout.release.set()
        assert await cache.resolve("digest", after_logout) is None
        assert after_logout.calls == 1
        before_logout.release.set()
        assert await first == ALICE  # began before the logout committed
        assert cache.get("digest") is None
        assert await cache.resolve("digest", after_logout) is None and after_logout.calls == 2

    asyncio.run(scenario())


def test_a_cancelled_request_does_not_cancel_the_lookup_the_others_wait_for():
    async def scenario() -> None:
        cache = TokenCache(ttl_s=60)
        lookup = CountingLookup([(ALICE, TOKEN_EXPIRY)])
        leader = asyncio.ensure_future(cache.resolve("digest", lookup))
        await asyncio.sleep(0)
        follower = asyncio.ensure_future(cache.resolve("digest", lookup))
        await asyncio.sleep(0)
        leader.cancel()
        await asyncio.sleep(0)
        lookup.release.set()
        assert await follower == ALICE
        assert leader.cancelled() and lookup.calls == 1
        assert cache.get("digest") == ALICE

    asyncio.run(scenario())


def test_a_failed_lookup_reaches_every_waiter_and_the_next_request_tries_again():
    async def scenario() -> None:
        cache = TokenCache(ttl_s=60)
        lookup = CountingLookup([OSError("database unreachable"), (ALICE, TOKEN_EXPIRY)])
        waiting = [asyncio.ensure_future(cache.resolve("digest", lookup)) for _ in range(3)]
        await asyncio.sleep(0)
        lookup.release.set()
        outcomes = await asyncio.gather(*waiting, return_exceptions=True)
        assert all(isinstance(outcome, OSError) for outcome in outcomes) and lookup.calls == 1
        assert await cache.resolve("digest", lookup) == ALICE and lookup.calls == 2

    asyncio.run(scenario())


def test_a_disabled_cache_still_shares_concurrent_lookups_but_keeps_nothing():
    async def scenario() -> None:
        cache = TokenCache(ttl_s=0)
        lookup = CountingLookup([(ALICE, TOKEN_EXPIRY)])
        lookup.release.set()
        assert await asyncio.gather(cache.resolve("digest", lookup), cache.resolve("digest", lookup)) == [ALICE, ALICE]
        assert lookup.calls == 1 and cache.get("digest") is None
        await cache.resolve("digest", lookup)
        assert lookup.calls == 2

    asyncio.run(scenario())


def test_forgetting_a_user_drops_every_token_of_theirs_and_only_theirs():
    """A revocation of all of a user's tokens (password change, role, disable) leaves none of them cached."""

    async def scenario() -> None:
        cache = TokenCache(ttl_s=60)
        bob = Principal(id=8, username="bob", role="viewer", disabled=False, must_change_password=False, created_at=ALICE.created_at)
        answers = {"alice-1": ALICE, "alice-2": ALICE, "bob-1": bob}
        for digest, principal in answers.items():
            lookup = CountingLookup([(principal, TOKEN_EXPIRY)])
            lookup.release.set()
            assert await cache.resolve(digest, lookup) == principal
        cache.forget_user(ALICE.id)
        assert cache.get("alice-1") is None and cache.get("alice-2") is None
        assert cache.get("bob-1") == bob

    asyncio.run(scenario())
