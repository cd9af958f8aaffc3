"""Typed refusals: why a console rule said no, as a reason code and a message in operator words.

The reason is not an HTTP status; ``app.server.routes.common`` maps each to one. ``retry_after_s``
(seconds) says when a refusal for lack of capacity is worth retrying.
"""

from __future__ import annotations

from enum import StrEnum
from typing import TypeVar

from sqlalchemy.orm import Session

Row = TypeVar("Row")


class Reason(StrEnum):
    NOT_FOUND = "not_found"
    """What the request names does not exist."""
    INVALID = "invalid"
    """The request breaks a rule on its own values (a document that does not validate, a reused key)."""
    CONFLICT = "conflict"
    """The state of the store or the rig forbids it now (a stale hash, a latched stop, a busy rig)."""
    UNAUTHENTICATED = "unauthenticated"
    """The credentials are wrong."""
    FORBIDDEN = "forbidden"
    """The user is known but this proof (the current password) is wrong."""
    BUSY = "busy"
    """No capacity now (the solver queue, the password pool, the login limits): retry later."""


class Refusal(Exception):
    """A console rule's refusal; ``message`` says what was refused and why."""

    def __init__(self, reason: Reason, message: str, *, retry_after_s: int | None = None) -> None:
        self.reason = reason
        self.message = message
        self.retry_after_s = retry_after_s
        super().__init__(message)


def not_found(what: str, item_id: int) -> Refusal:
    return Refusal(Reason.NOT_FOUND, f"{what} {item_id} not found")


def conflict(message: str) -> Refusal:
    return Refusal(Reason.CONFLICT, message)


def invalid(message: str) -> Refusal:
    return Refusal(Reason.INVALID, message)


def found(session: Session, model: type[Row], item_id: int, what: str) -> Row:
    """The row of ``model`` with primary key ``item_id``, or ``NOT_FOUND`` naming it as ``what``."""
    row = session.get(model, item_id)
    if row is None:
        raise not_found(what, item_id)
    return row
