"""User management (admin only)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, status
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from app.server.audit import audit
from app.server.deps import Admin, ReadSession, ServicesDep, WriteSession, client_address
from app.server.models import User
from app.server.routes.common import PathId, get_or_404
from app.server.schemas import ErrorPublic, UserCreate, UserPublic, UserUpdate

router = APIRouter(prefix="/users", tags=["users"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})


@router.get("", response_model=list[UserPublic])
def list_users(admin: Admin, session: ReadSession) -> list[User]:
    return list(session.scalars(select(User).order_by(User.id)))


@router.post("", response_model=UserPublic, status_code=201, responses={409: {"model": ErrorPublic}})
def create_user(body: UserCreate, admin: Admin, request: Request, services: ServicesDep, session: WriteSession) -> User:
    password_hash = services.passwords.hash(body.password)
    user = User(username=body.username, password_hash=password_hash, role=body.role, must_change_password=True)
    try:
        with session.begin():
            session.add(user)
            session.flush()
            audit(session, "user.create", actor=admin, target_type="user", target_id=user.id, client=client_address(request),
                  username=body.username, role=body.role)
    except IntegrityError:
        raise HTTPException(status.HTTP_409_CONFLICT, f"username: {body.username!r} is taken") from None
    return user


@router.patch("/{user_id}", response_model=UserPublic, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def update_user(
    user_id: PathId, body: UserUpdate, admin: Admin, request: Request, services: ServicesDep, session: WriteSession,
) -> User:
    with session.begin():
        user = get_or_404(session, User, user_id, "user")
        if user.id == admin.id and (body.disabled or (body.role is not None and body.role != "admin")):
            raise HTTPException(status.HTTP_409_CONFLICT, "an admin cannot disable or demote their own account")
        changes = body.model_dump(exclude_none=True)
        for name, value in changes.items():
            setattr(user, name, value)
        audit(session, "user.update", actor=admin, target_type="user", target_id=user.id, client=client_address(request), **changes)
    services.tokens.forget_user(user.id)
    return user
