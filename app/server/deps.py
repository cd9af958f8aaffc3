"""Dependencies: settings, services, database sessions, the authenticated user and role checks.

Every dependency here is ``async def``: FastAPI runs a plain ``def`` dependency in the thread pool,
one hop per dependency per request, and those hops (not the database) were most of the CPU time
of a read. Work that blocks (a database read on a cache miss, the audit row of a refusal) goes to
the thread pool explicitly; the route function itself then is the request's only hop.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Coroutine
from datetime import datetime, timezone
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import select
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
    status.HTTP_401_UNAUTHORIZED, "not authenticated: send 'Authorization: Bearer <token>' from POST /api/v1/auth/token",
    headers={"WWW-Authenticate": "Bearer"},
)


def _token_principal(services: Services, digest: str) -> tuple[Principal, datetime] | None:
    """The user of a valid, unexpired, unrevoked token of an enabled account, read from the store."""
    with services.database.read_sessions() as session:
        row = session.execute(select(Token, User).join(User, User.id == Token.user_id).where(Token.token_sha256 == digest)).first()
    if row is None:
        return None
    token, user = row
    if token.revoked_at is not None or token.expires_at <= datetime.now(timezone.utc) or user.disabled:
        return None
    return Principal.of(user), token.expires_at


async def authenticated_user(
    services: ServicesDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> Principal:
    """The user of a valid, unexpired, unrevoked bearer token (password change not yet enforced)."""
    if credentials is None or credentials.scheme.lower() != "bearer" or not credentials.credentials:
        raise UNAUTHENTICATED
    if len(credentials.credentials) > 256:
        raise UNAUTHENTICATED
    digest = token_digest(credentials.credentials)
    principal = services.tokens.get(digest)
    if principal is not None:
        return principal
    found = await run_in_threadpool(_token_principal, services, digest)
    if found is None:
        raise UNAUTHENTICATED
    principal, expires_at = found
    services.tokens.put(digest, principal, expires_at)
    return principal


AnyAuthenticatedUser = Annotated[Principal, Depends(authenticated_user)]


async def current_user(user: AnyAuthenticatedUser, services: ServicesDep, request: Request) -> Principal:
    if user.must_change_password:
        await run_in_threadpool(
            refuse, services, user, request, "password change required before anything else (POST /api/v1/auth/password)")
    return user


CurrentUser = Annotated[Principal, Depends(current_user)]


def refuse(services: Services, user: Principal | User | None, request: Request, message: str,
           code: int = status.HTTP_403_FORBIDDEN) -> None:
    """Audit a refusal in its own transaction, then raise it."""
    with services.database.write_sessions.begin() as session:
        audit(session, "refused", actor=user, outcome="refused", client=client_address(request),
              method=request.method, path=request.url.path, status=code, reason=message)
    raise HTTPException(code, message)


def role_at_least(role: str) -> Callable[..., Coroutine[Any, Any, Principal]]:
    """Dependency: the current user if their role is ``role`` or higher, else 403 (audited)."""
    rank = ROLES.index(role)

    async def check(user: CurrentUser, services: ServicesDep, request: Request) -> Principal:
        if ROLES.index(user.role) < rank:
            await run_in_threadpool(refuse, services, user, request, f"role '{user.role}' may not do this; it needs '{role}' or higher")
        return user

    check.__name__ = f"role_at_least_{role}"
    return check


Viewer = Annotated[Principal, Depends(role_at_least("viewer"))]
Planner = Annotated[Principal, Depends(role_at_least("planner"))]
Operator = Annotated[Principal, Depends(role_at_least("operator"))]
Admin = Annotated[Principal, Depends(role_at_least("admin"))]
