"""Log in (opaque bearer tokens), log out, change password.

Login and password change are coroutines: their Argon2 work is awaited on the password pool
(``Passwords.verify_in_pool``/``hash_in_pool``), only their short database writes use the thread
pool, so a flood of logins never holds the threads other routes need. A login reserves its slots
in the failed-login limits (``app.server.ratelimit``) before its password is checked; a user
unknown, disabled or with another password is refused alike (``UNAUTHENTICATED``), and audited.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from datetime import datetime, timedelta, timezone

from sqlalchemy import Connection, bindparam, select, update
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.server.audit import audit
from app.server.models import Token, User, username_key
from app.server.principals import Principal
from app.server.ratelimit import LoginRefused
from app.server.schemas import LoginRequest, PasswordChange, TokenPublic, UserPublic
from app.server.security import PasswordHashingBusy, new_token, revoke_user_tokens
from app.server.security import token_digest as digest_of
from app.server.services import Services
from app.server.services.refusals import Reason, Refusal, conflict, invalid
from app.server.services.users import hash_password, hashing_busy, verify_password

log = logging.getLogger(__name__)

PRINCIPAL_COLUMNS = tuple(getattr(User, name) for name in Principal.__dataclass_fields__)
LOGIN_ACCOUNT = select(*PRINCIPAL_COLUMNS, User.password_hash).where(User.username_key == bindparam("key"))
PASSWORD_HASH = select(User.password_hash).where(User.id == bindparam("user_id"))


def wrong_credentials() -> Refusal:
    return Refusal(Reason.UNAUTHENTICATED, "wrong username or password")


def _principal(row: object) -> Principal:
    return Principal(**{name: getattr(row, name) for name in Principal.__dataclass_fields__})


def _login_account(connection: Connection, key: str) -> tuple[Principal, str] | None:
    row = connection.execute(LOGIN_ACCOUNT, {"key": key}).first()
    return None if row is None else (_principal(row), row.password_hash)


def _password_hash(connection: Connection, user_id: int) -> str:
    return connection.execute(PASSWORD_HASH, {"user_id": user_id}).scalar_one()


def _audit_refused_login(services: Services, user: Principal | None, username: str, client: str, reason: str) -> None:
    with services.database.write_sessions.begin() as session:
        audit(session, "login", actor=user, actor_name=username[:64], outcome="refused", client=client, reason=reason)


def _issue_token(services: Services, user_id: int, verified_hash: str, client: str) -> tuple[str, datetime, Principal] | None:
    """A token for the user, unless their password changed or they were disabled since the hash was checked."""
    with services.database.write_sessions.begin() as session:
        row = session.execute(select(*PRINCIPAL_COLUMNS, User.password_hash).where(User.id == user_id).with_for_update()).first()
        if row is None or row.password_hash != verified_hash or row.disabled:
            return None
        user = _principal(row)
        token = new_token()
        expires_at = datetime.now(timezone.utc) + timedelta(seconds=services.settings.token_ttl_s)
        session.add(Token(token_sha256=digest_of(token), user_id=user.id, expires_at=expires_at))
        audit(session, "login", actor=user, client=client)
    return token, expires_at, user


async def _refuse_limited_login(services: Services, refused: LoginRefused, username: str, client: str) -> Refusal:
    reason = f"too many failed logins for this {refused.scope}"
    if refused.audit:
        await run_in_threadpool(_audit_refused_login, services, None, username, client, reason)
    return Refusal(Reason.BUSY, f"{reason}; retry in {refused.retry_after_s} s", retry_after_s=refused.retry_after_s)


async def _refuse_busy_login(services: Services, busy: PasswordHashingBusy, username: str, client: str) -> Refusal:
    if services.login_limits.first_refusal_in_window("password hashing"):
        log.warning("password hashing at capacity (%d hashes pending): logins get 429 until it drains", services.passwords.pending)
        await run_in_threadpool(_audit_refused_login, services, None, username, client, "password hashing at capacity")
    return hashing_busy(busy)


async def login(services: Services, body: LoginRequest, client: str) -> TokenPublic:
    key = username_key(body.username)
    attempt = services.login_limits.reserve(key, client)
    if isinstance(attempt, LoginRefused):
        raise await _refuse_limited_login(services, attempt, body.username, client)
    account = await services.database.read(_login_account, key)
    user, password_hash = account if account is not None else (None, None)
    try:
        # Also for unknown users (equal timing); outside any write transaction.
        verified = await services.passwords.verify_in_pool(body.password, password_hash)
    except PasswordHashingBusy as busy:
        attempt.give_back()
        raise await _refuse_busy_login(services, busy, body.username, client) from None
    if not verified or user is None or user.disabled:
        reason = "disabled account" if user is not None and user.disabled and verified else "wrong username or password"
        await run_in_threadpool(_audit_refused_login, services, user, body.username, client, reason)
        raise wrong_credentials()
    issued = await run_in_threadpool(_issue_token, services, user.id, password_hash, client)
    if issued is None:
        await run_in_threadpool(
            _audit_refused_login, services, user, body.username, client, "password changed or account disabled during the login"
        )
        raise wrong_credentials()
    attempt.give_back()
    token, expires_at, user = issued
    return TokenPublic(access_token=token, expires_at=expires_at, user=UserPublic.model_validate(user))


def logout(services: Services, session: Session, token_digest: str, user: Principal, client: str) -> None:
    """Revoke the token whose SHA-256 is ``token_digest``."""
    with session.begin():
        session.execute(
            update(Token)
            .where(Token.token_sha256 == token_digest, Token.revoked_at.is_(None))
            .values(revoked_at=datetime.now(timezone.utc))
        )
        audit(session, "logout", actor=user, client=client)
    services.tokens.forget_token(token_digest)


def _audit_refused_password_change(services: Services, user: Principal, client: str, reason: str) -> None:
    with services.database.write_sessions.begin() as session:
        audit(session, "password.change", actor=user, outcome="refused", client=client, reason=reason)


def _store_new_password(services: Services, user: Principal, old_hash: str, new_hash: str, client: str) -> tuple[str, datetime] | None:
    """Replace ``old_hash`` (None if it is no longer the stored one), revoke every token of the user, the
    one making the change included, and issue the one token that is valid now; one transaction."""
    with services.database.write_sessions.begin() as session:
        replaced = session.execute(
            update(User)
            .where(User.id == user.id, User.password_hash == old_hash)
            .values(password_hash=new_hash, must_change_password=False)
        ).rowcount
        if not replaced:
            return None
        revoked = revoke_user_tokens(session, user.id)
        token = new_token()
        expires_at = datetime.now(timezone.utc) + timedelta(seconds=services.settings.token_ttl_s)
        session.add(Token(token_sha256=digest_of(token), user_id=user.id, expires_at=expires_at))
        audit(session, "password.change", actor=user, client=client, revoked_tokens=revoked)
    return token, expires_at


async def change_password(services: Services, body: PasswordChange, user: Principal, client: str) -> TokenPublic:
    """Set a new password. Every token of the user is revoked, the one making the change too; the answer
    carries the new token, the only one valid now."""
    old_hash = await services.database.read(_password_hash, user.id)
    if not await verify_password(services, body.current_password, old_hash):
        await run_in_threadpool(_audit_refused_password_change, services, user, client, "wrong current password")
        raise Refusal(Reason.FORBIDDEN, "current_password: wrong password")
    if body.new_password == body.current_password:
        raise invalid("new_password: must differ from the current password")
    new_hash = await hash_password(services, body.new_password)
    stored = await run_in_threadpool(_store_new_password, services, user, old_hash, new_hash, client)
    services.tokens.forget_user(user.id)
    if stored is None:
        raise conflict("current_password: the password was changed meanwhile; log in again")
    token, expires_at = stored
    return TokenPublic(access_token=token, expires_at=expires_at, user=UserPublic.model_validate(replace(user, must_change_password=False)))
