"""Dependencies: settings, services, database sessions, the authenticated user and role checks.

Every dependency here is ``async def``: FastAPI runs a plain ``def`` dependency in the thread pool,
one hop per dependency per request, and those hops (not the database) were most of the CPU time
of a read. The token lookup on a cache miss is a ``Database.read``; the audit row of a refusal,
a write, goes to the thread pool explicitly.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Coroutine
from datetime import datetime, timezone
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import Connection, bindparam, select
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.server.audit import audit
from app.server.models import ROLES, Token, User
from app.server.principals import Principal
from app.server.security import token_digest
from app.server.services import Services
from app.server.settings import ServerSettings


async def app_settings(request: Request) -> ServerSettings:
    """The settings the app was created with (`create_app(settings)`)."""
    return request.app.state.settings


SettingsDep = Annotated[ServerSettings, Depends(app_settings)]
bearer = HTTPBearer(auto_error=False, description="opaque token from POST /api/v1/auth/token")


async def get_services(request: Request) -> Services:
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]


async def write_session(services: ServicesDep) -> AsyncIterator[Session]:
    """A session whose first statement starts an immediate (write-locking) transaction on SQLite.

    Routes commit inside ``with session.begin()``; closing after that touches no database.
    """
    session = services.database.write_sessions()
    try:
        yield session
    finally:
        await run_in_threadpool(session.close) if session.in_transaction() else session.close()


async def read_session(services: ServicesDep) -> AsyncIterator[Session]:
    """A session for reads.

    Closing it ends its read transaction, a ROLLBACK that changes nothing: microseconds on SQLite,
    one round trip on PostgreSQL, either way cheaper than a thread-pool hop, so it runs in place.
    """
    session = services.database.read_sessions()
    try:
        yield session
    finally:
        session.close()


WriteSession = Annotated[Session, Depends(write_session)]
ReadSession = Annotated[Session, Depends(read_session)]


def client_address(request: Request) -> str:
    return request.client.host if request.client else "unknown"


UNAUTHENTICATED = HTTPException(
    status.HTTP_401_UNAUTHORIZED,
    "not authenticated: send 'Authorization: Bearer <token>' from POST /api/v1/auth/token",
    headers={"WWW-Authenticate": "Bearer"},
)


TOKEN_PRINCIPAL = (
    select(Token.revoked_at, Token.expires_at, *(getattr(User, name) for name in Principal.__dataclass_fields__))
    .join(User, User.id == Token.user_id)
    .where(Token.token_sha256 == bindparam("digest"))
)


def _token_principal(connection: Connection, digest: str) -> tuple[Principal, datetime] | None:
    """The user of a valid, unexpired, unrevoked token of an enabled account, read from the store."""
    row = connection.execute(TOKEN_PRINCIPAL, {"digest": digest}).first()
    if row is None or row.revoked_at is not None or row.expires_at <= datetime.now(timezone.utc) or row.disabled:
        return None
    return Principal(**{name: getattr(row, name) for name in Principal.__dataclass_fields__}), row.expires_at


async def _principal(services: Services, credentials: HTTPAuthorizationCredentials | None) -> Principal:
    """The user of a valid, unexpired, unrevoked bearer token (password change not yet enforced)."""
    if credentials is None or credentials.scheme.lower() != "bearer" or not credentials.credentials:
        raise UNAUTHENTICATED
    if len(credentials.credentials) > 256:
        raise UNAUTHENTICATED
    digest = token_digest(credentials.credentials)
    principal = await services.tokens.resolve(digest, lambda: services.database.read(_token_principal, digest))
    if principal is None:
        raise UNAUTHENTICATED
    return principal


async def token_principal(services: Services, authorization: str | None) -> Principal | None:
    """The user of an ``Authorization`` header's valid token, or None (for audit rows that accept both)."""
    scheme, _, token = (authorization or "").partition(" ")
    try:
        return await _principal(services, HTTPAuthorizationCredentials(scheme=scheme, credentials=token.strip()))
    except HTTPException:
        return None


Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]


async def authenticated_user(request: Request, credentials: Credentials) -> Principal:
    """The user of a valid bearer token, even one who must still change their password."""
    return await _principal(request.app.state.services, credentials)


AnyAuthenticatedUser = Annotated[Principal, Depends(authenticated_user)]


def refuse(
    services: Services, user: Principal | User | None, request: Request, message: str, code: int = status.HTTP_403_FORBIDDEN
) -> None:
    """Audit a refusal in its own transaction, then raise it."""
    with services.database.write_sessions.begin() as session:
        audit(
            session,
            "refused",
            actor=user,
            outcome="refused",
            client=client_address(request),
            method=request.method,
            path=request.url.path,
            status=code,
            reason=message,
        )
    raise HTTPException(code, message)


def role_at_least(role: str) -> Callable[..., Coroutine[Any, Any, Principal]]:
    """Dependency: the authenticated user if their password is changed and their role is ``role`` or higher.

    Otherwise 403, audited. One dependency (with the bearer scheme under it) rather than a chain:
    every dependency level costs a pass of FastAPI's resolver on every request.
    """
    rank = ROLES.index(role)

    async def check(request: Request, credentials: Credentials) -> Principal:
        services: Services = request.app.state.services
        user = await _principal(services, credentials)
        if user.must_change_password:
            await run_in_threadpool(
                refuse, services, user, request, "password change required before anything else (POST /api/v1/auth/password)"
            )
        if ROLES.index(user.role) < rank:
            await run_in_threadpool(refuse, services, user, request, f"role '{user.role}' may not do this; it needs '{role}' or higher")
        return user

    check.__name__ = f"role_at_least_{role}"
    return check


Viewer = Annotated[Principal, Depends(role_at_least("viewer"))]
Planner = Annotated[Principal, Depends(role_at_least("planner"))]
Operator = Annotated[Principal, Depends(role_at_least("operator"))]
Admin = Annotated[Principal, Depends(role_at_least("admin"))]
