"""User management (admin only).

Usernames are unique after folding (``app.server.models.username_key``): ``ADMIN`` next to
``admin`` is a 409. Changing a user's role or disabled flag revokes all of their tokens (so
re-enabling a user revives none); the new password of a created user is hashed on the password pool.
"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, status
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from starlette.concurrency import run_in_threadpool

from app.server.audit import audit
from app.server.deps import Admin, ReadSession, ServicesDep, WriteSession, client_address
from app.server.models import User
from app.server.principals import Principal
from app.server.routes.auth import hashing_busy
from app.server.routes.common import PathId, get_or_404
from app.server.schemas import ErrorPublic, UserCreate, UserPublic, UserUpdate
from app.server.security import PasswordHashingBusy, revoke_user_tokens
from app.server.services import Services

router = APIRouter(prefix="/users", tags=["users"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})


@router.get("", response_model=list[UserPublic])
def list_users(admin: Admin, session: ReadSession) -> list[User]:
    return list(session.scalars(select(User).order_by(User.id)))


def _insert_user(services: Services, admin: Principal, body: UserCreate, password_hash: str, client: str) -> User:
    user = User(username=body.username, password_hash=password_hash, role=body.role, must_change_password=True)
    try:
        with services.database.write_sessions.begin() as session:
            session.add(user)
            session.flush()
            audit(session, "user.create", actor=admin, target_type="user", target_id=user.id, client=client,
                  username=body.username, role=body.role)
    except IntegrityError:
        raise HTTPException(status.HTTP_409_CONFLICT,
                            f"username: {body.username!r} is taken (usernames are compared ignoring case and width)") from None
    return user


@router.post("", response_model=UserPublic, status_code=201, responses={409: {"model": ErrorPublic}, 429: {"model": ErrorPublic}})
async def create_user(body: UserCreate, admin: Admin, request: Request, services: ServicesDep) -> User:
    try:
        password_hash = await services.passwords.hash_in_pool(body.password)
    except PasswordHashingBusy as busy:
        raise hashing_busy(busy) from None
    return await run_in_threadpool(_insert_user, services, admin, body, password_hash, client_address(request))


@router.patch("/{user_id}", response_model=UserPublic, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def update_user(
    user_id: PathId, body: UserUpdate, admin: Admin, request: Request, services: ServicesDep, session: WriteSession,
) -> User:
    with session.begin():
        user = get_or_404(session, User, user_id, "user")
        if user.id == admin.id and (body.disabled or (body.role is not None and body.role != "admin")):
            raise HTTPException(status.HTTP_409_CONFLICT, "an admin cannot disable or demote their own account")
        changes = body.model_dump(exclude_none=True)
        access_changes = any(getattr(user, name) != value for name, value in changes.items())
        for name, value in changes.items():
            setattr(user, name, value)
        # Any change of role or disabled flag logs the user out everywhere: no token outlives it.
        revoked = revoke_user_tokens(session, user.id) if access_changes else 0
        audit(session, "user.update", actor=admin, target_type="user", target_id=user.id, client=client_address(request),
              revoked_tokens=revoked, **changes)
    services.tokens.forget_user(user.id)
    return user
