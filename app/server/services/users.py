"""User management (admin only).

Usernames are unique after folding (``app.server.models.username_key``): ``ADMIN`` next to
``admin`` is a conflict. An admin can neither disable nor demote their own account. Changing a
user's role or disabled flag revokes all of their tokens (so re-enabling a user revives none); the
password of a created user is hashed on the password pool.
"""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.server.audit import audit
from app.server.models import User
from app.server.principals import Principal
from app.server.schemas import UserCreate, UserUpdate
from app.server.security import PasswordHashingBusy, revoke_user_tokens
from app.server.services import Services
from app.server.services.refusals import Reason, Refusal, conflict, found


def hashing_busy(busy: PasswordHashingBusy) -> Refusal:
    return Refusal(Reason.BUSY, "password: too many password checks at once; retry shortly", retry_after_s=busy.retry_after_s)


async def hash_password(services: Services, password: str) -> str:
    """``password`` hashed on the password pool; ``BUSY`` when the pool is at capacity."""
    try:
        return await services.passwords.hash_in_pool(password)
    except PasswordHashingBusy as busy:
        raise hashing_busy(busy) from None


async def verify_password(services: Services, password: str, password_hash: str | None) -> bool:
    """``password`` checked against ``password_hash`` on the password pool; ``BUSY`` when it is at capacity."""
    try:
        return await services.passwords.verify_in_pool(password, password_hash)
    except PasswordHashingBusy as busy:
        raise hashing_busy(busy) from None


def users(session: Session) -> list[User]:
    return list(session.scalars(select(User).order_by(User.id)))


def _insert(services: Services, admin: Principal, body: UserCreate, password_hash: str, client: str) -> User:
    user = User(username=body.username, password_hash=password_hash, role=body.role, must_change_password=True)
    try:
        with services.database.write_sessions.begin() as session:
            session.add(user)
            session.flush()
            audit(
                session,
                "user.create",
                actor=admin,
                target_type="user",
                target_id=user.id,
                client=client,
                username=body.username,
                role=body.role,
            )
    except IntegrityError:
        raise conflict(f"username: {body.username!r} is taken (usernames are compared ignoring case and width)") from None
    return user


async def create(services: Services, body: UserCreate, admin: Principal, client: str) -> User:
    """A new user who must change the password given here at first login."""
    password_hash = await hash_password(services, body.password)
    return await run_in_threadpool(_insert, services, admin, body, password_hash, client)


def change(services: Services, session: Session, user_id: int, body: UserUpdate, admin: Principal, client: str) -> User:
    with session.begin():
        user = found(session, User, user_id, "user")
        if user.id == admin.id and (body.disabled or (body.role is not None and body.role != "admin")):
            raise conflict("an admin cannot disable or demote their own account")
        changes = body.model_dump(exclude_none=True)
        access_changes = any(getattr(user, name) != value for name, value in changes.items())
        for name, value in changes.items():
            setattr(user, name, value)
        # Any change of role or disabled flag logs the user out everywhere: no token outlives it.
        revoked = revoke_user_tokens(session, user.id) if access_changes else 0
        audit(session, "user.update", actor=admin, target_type="user", target_id=user.id, client=client, revoked_tokens=revoked, **changes)
    services.tokens.forget_user(user.id)
    return user
