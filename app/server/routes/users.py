"""User management (admin only; the rules are ``app.server.services.users``): usernames unique after
folding, no admin disabling or demoting themselves, and a change of role or disabled flag revokes
all of the user's tokens."""

from __future__ import annotations

from fastapi import APIRouter, Request

from app.server.deps import Admin, ReadSession, ServicesDep, WriteSession, client_address
from app.server.models import User
from app.server.routes.common import PathId
from app.server.schemas import ErrorPublic, UserCreate, UserPublic, UserUpdate
from app.server.services import users

router = APIRouter(prefix="/users", tags=["users"], responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})


@router.get("", response_model=list[UserPublic])
def list_users(admin: Admin, session: ReadSession) -> list[User]:
    return users.users(session)


@router.post("", response_model=UserPublic, status_code=201, responses={409: {"model": ErrorPublic}, 429: {"model": ErrorPublic}})
async def create_user(body: UserCreate, admin: Admin, request: Request, services: ServicesDep) -> User:
    return await users.create(services, body, admin, client_address(request))


@router.patch("/{user_id}", response_model=UserPublic, responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
def update_user(
    user_id: PathId,
    body: UserUpdate,
    admin: Admin,
    request: Request,
    services: ServicesDep,
    session: WriteSession,
) -> User:
    return users.change(services, session, user_id, body, admin, client_address(request))
