"""Log in (opaque bearer tokens), log out, who am I, change password."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

from fastapi import APIRouter, HTTPException, Request, status
from sqlalchemy import select, update

from app.server.audit import audit
from app.server.deps import AnyAuthenticatedUser, ServicesDep, WriteSession, client_address
from app.server.models import Token, User
from app.server.schemas import ErrorPublic, LoginRequest, PasswordChange, TokenPublic, UserPublic
from app.server.security import new_token, token_digest

router = APIRouter(prefix="/auth", tags=["auth"])


@router.post("/token", response_model=TokenPublic, responses={401: {"model": ErrorPublic}, 429: {"model": ErrorPublic}})
def login(body: LoginRequest, request: Request, services: ServicesDep) -> TokenPublic:
    client = client_address(request)
    limit_key = f"{body.username}|{client}"
    if services.login_limiter.blocked(limit_key):
        with services.database.write_sessions.begin() as session:
            audit(session, "login", actor=None, actor_name=body.username[:64], outcome="refused", client=client,
                  reason="too many failed logins")
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, "too many failed logins; wait a minute",
                            headers={"Retry-After": "60"})
    with services.database.read_sessions() as read:
        user = read.scalars(select(User).where(User.username == body.username)).first()
    # Argon2 runs outside any write transaction, and also for unknown users (equal timing).
    verified = services.passwords.verify(body.password, user.password_hash if user else None)
    with services.database.write_sessions.begin() as session:
        if not verified or user is None or user.disabled:
            services.login_limiter.hit(limit_key)
            reason = "disabled account" if user is not None and user.disabled and verified else "wrong username or password"
            audit(session, "login", actor=user, actor_name=body.username[:64], outcome="refused", client=client, reason=reason)
            token = None
        else:
            token = new_token()
            expires_at = datetime.now(timezone.utc) + timedelta(seconds=services.settings.token_ttl_s)
            session.add(Token(token_sha256=token_digest(token), user_id=user.id, expires_at=expires_at))
            audit(session, "login", actor=user, client=client)
    if token is None or user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password", headers={"WWW-Authenticate": "Bearer"})
    return TokenPublic(access_token=token, expires_at=expires_at, user=UserPublic.model_validate(user))


@router.post("/logout", status_code=204, responses={401: {"model": ErrorPublic}})
def logout(user: AnyAuthenticatedUser, request: Request, services: ServicesDep, session: WriteSession) -> None:
    digest = token_digest(request.headers.get("authorization", "").split(" ", 1)[-1])
    with session.begin():
        session.execute(update(Token).where(Token.token_sha256 == digest, Token.revoked_at.is_(None))
                        .values(revoked_at=datetime.now(timezone.utc)))
        audit(session, "logout", actor=user, client=client_address(request))
    services.tokens.forget_token(digest)


@router.get("/me", response_model=UserPublic, responses={401: {"model": ErrorPublic}})
async def me(user: AnyAuthenticatedUser) -> UserPublic:
    return UserPublic.model_validate(user)


@router.post("/password", status_code=204, responses={401: {"model": ErrorPublic}, 403: {"model": ErrorPublic}})
def change_password(
    body: PasswordChange, user: AnyAuthenticatedUser, request: Request, services: ServicesDep, session: WriteSession,
) -> None:
    with services.database.read_sessions() as read:
        password_hash = read.scalars(select(User.password_hash).where(User.id == user.id)).one()
    if not services.passwords.verify(body.current_password, password_hash):
        with session.begin():
            audit(session, "password.change", actor=user, outcome="refused", client=client_address(request),
                  reason="wrong current password")
        raise HTTPException(status.HTTP_403_FORBIDDEN, "current_password: wrong password")
    if body.new_password == body.current_password:
        raise HTTPException(422, "new_password: must differ from the current password")
    new_hash = services.passwords.hash(body.new_password)
    with session.begin():
        session.execute(update(User).where(User.id == user.id).values(password_hash=new_hash, must_change_password=False))
        audit(session, "password.change", actor=user, client=client_address(request))
    services.tokens.forget_user(user.id)

