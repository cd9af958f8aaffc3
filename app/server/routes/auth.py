"""Log in (opaque bearer tokens), log out, who am I, change password (the rules are
``app.server.services.auth``). Login and password change are ``async def``: their Argon2 work is
awaited on the password pool, so a flood of logins never holds the threads other routes need."""

from __future__ import annotations

from fastapi import APIRouter, Request

from app.server.deps import AnyAuthenticatedUser, ServicesDep, WriteSession, client_address
from app.server.schemas import ErrorPublic, LoginRequest, PasswordChange, TokenPublic, UserPublic
from app.server.security import token_digest
from app.server.services import auth

router = APIRouter(prefix="/auth", tags=["auth"])


@router.post("/token", response_model=TokenPublic, responses={401: {"model": ErrorPublic}, 429: {"model": ErrorPublic}})
async def login(body: LoginRequest, request: Request, services: ServicesDep) -> TokenPublic:
    return await auth.login(services, body, client_address(request))


@router.post("/logout", status_code=204, responses={401: {"model": ErrorPublic}})
def logout(user: AnyAuthenticatedUser, request: Request, services: ServicesDep, session: WriteSession) -> None:
    digest = token_digest(request.headers.get("authorization", "").split(" ", 1)[-1])
    auth.logout(services, session, digest, user, client_address(request))


@router.get("/me", response_model=UserPublic, responses={401: {"model": ErrorPublic}})
async def me(user: AnyAuthenticatedUser) -> UserPublic:
    return UserPublic.model_validate(user)


@router.post(
    "/password",
    response_model=TokenPublic,
    responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}, 409: {"model": ErrorPublic}, 429: {"model": ErrorPublic}},
)
async def change_password(body: PasswordChange, user: AnyAuthenticatedUser, request: Request, services: ServicesDep) -> TokenPublic:
    """Set a new password. Every token of the user is revoked, the one making the change too; the answer
    carries the new token, the only one valid now."""
    return await auth.change_password(services, body, user, client_address(request))
