"""Dependencies: settings, services, database sessions, the authenticated user and role checks."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from datetime import datetime, timezone
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.server.audit import audit
from app.server.models import ROLES, Token, User
from app.server.security import token_digest
from app.server.services import Services
from app.server.settings import ServerSettings

def app_settings(request: Request) -> ServerSettings:
    """The settings the app was created with (`create_app(settings)`)."""
    return request.app.state.settings


SettingsDep = Annotated[ServerSettings, Depends(app_settings)]
bearer = HTTPBearer(auto_error=False, description="opaque token from POST /api/v1/auth/token")


def get_services(request: Request) -> Services:
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]


def write_session(services: ServicesDep) -> Iterator[Session]:
    """A session whose first statement starts an immediate (write-locking) transaction on SQLite."""
    with services.database.write_sessions() as session:
        yield session


def read_session(services: ServicesDep) -> Iterator[Session]:
    with services.database.read_sessions() as session:
        yield session


WriteSession = Annotated[Session, Depends(write_session)]
ReadSession = Annotated[Session, Depends(read_session)]


def client_address(request: Request) -> str:
    return request.client.host if request.client else "unknown"


UNAUTHENTICATED = HTTPException(
    status.HTTP_401_UNAUTHORIZED, "not authenticated: send 'Authorization: Bearer <token>' from POST /api/v1/auth/token",
    headers={"WWW-Authenticate": "Bearer"},
)


def authenticated_user(
    services: ServicesDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> User:
    """The user of a valid, unexpired, unrevoked bearer token (password change not yet enforced)."""
    if credentials is None or credentials.scheme.lower() != "bearer" or not credentials.credentials:
        raise UNAUTHENTICATED
    if len(credentials.credentials) > 256:
        raise UNAUTHENTICATED
    now = datetime.now(timezone.utc)
    with services.database.read_sessions() as session:
        row = session.execute(
            select(Token, User).join(User, User.id == Token.user_id)
            .where(Token.token_sha256 == token_digest(credentials.credentials))
        ).first()
    if row is None:
        raise UNAUTHENTICATED
    token, user = row
    if token.revoked_at is not None or token.expires_at <= now or user.disabled:
        raise UNAUTHENTICATED
    return user


AnyAuthenticatedUser = Annotated[User, Depends(authenticated_user)]


def current_user(user: AnyAuthenticatedUser, services: ServicesDep, request: Request) -> User:
    if user.must_change_password:
        refuse(services, user, request, "password change required before anything else (POST /api/v1/auth/password)")
    return user


CurrentUser = Annotated[User, Depends(current_user)]


def refuse(services: Services, user: User | None, request: Request, message: str, code: int = status.HTTP_403_FORBIDDEN) -> None:
    """Audit a refusal in its own transaction, then raise it."""
    with services.database.write_sessions.begin() as session:
        audit(session, "refused", actor=user, outcome="refused", client=client_address(request),
              method=request.method, path=request.url.path, status=code, reason=message)
    raise HTTPException(code, message)


def role_at_least(role: str) -> Callable[..., User]:
    """Dependency: the current user if their role is ``role`` or higher, else 403 (audited)."""
    rank = ROLES.index(role)

    def check(user: CurrentUser, services: ServicesDep, request: Request) -> User:
        if ROLES.index(user.role) < rank:
            refuse(services, user, request, f"role '{user.role}' may not do this; it needs '{role}' or higher")
        return user

    check.__name__ = f"role_at_least_{role}"
    return check


Viewer = Annotated[User, Depends(role_at_least("viewer"))]
Planner = Annotated[User, Depends(role_at_least("planner"))]
Operator = Annotated[User, Depends(role_at_least("operator"))]
Admin = Annotated[User, Depends(role_at_least("admin"))]
