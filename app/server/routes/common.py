"""What the resource routers share: refusals as responses, path and query parameters, column
selection for the hot reads, and server-sent progress streams."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import Path, Query, Request, status
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import BaseModel
from sqlalchemy import Connection, Row as CoreRow, Select
from sqlalchemy.orm.attributes import InstrumentedAttribute

from app.server.schemas import MIN_SPEED_SCALE
from app.server.services.refusals import Reason, Refusal, not_found
from app.server.workers.progress import ProgressBoard

PathId = Annotated[int, Path(ge=1, le=2**53)]
FrameIndex = Annotated[int, Path(ge=0, le=2**31, description="the frame's index k in the result's frames, 0 <= k < their count")]
SpeedScaleQuery = Annotated[float, Query(ge=MIN_SPEED_SCALE, le=1.0, description="fraction of full speed the plan runs at, 0.01 <= s <= 1")]
STREAM_POLL_S = 0.05
STREAM_KEEPALIVE_S = 10.0

STATUS_OF_REASON = {
    Reason.NOT_FOUND: status.HTTP_404_NOT_FOUND,
    Reason.INVALID: 422,  # Starlette deprecates the name HTTP_422_UNPROCESSABLE_ENTITY
    Reason.CONFLICT: status.HTTP_409_CONFLICT,
    Reason.UNAUTHENTICATED: status.HTTP_401_UNAUTHORIZED,
    Reason.FORBIDDEN: status.HTTP_403_FORBIDDEN,
    Reason.BUSY: status.HTTP_429_TOO_MANY_REQUESTS,
}


async def refusal_response(request: Request, refusal: Exception) -> JSONResponse:
    """The response to a service's ``Refusal`` (the app's handler for them): its reason's status,
    ``{"detail": message}``, ``Retry-After`` when it says when to retry, ``WWW-Authenticate`` on 401."""
    assert isinstance(refusal, Refusal)
    headers = {}
    if refusal.retry_after_s is not None:
        headers["Retry-After"] = str(refusal.retry_after_s)
    if refusal.reason is Reason.UNAUTHENTICATED:
        headers["WWW-Authenticate"] = "Bearer"
    return JSONResponse({"detail": refusal.message}, status_code=STATUS_OF_REASON[refusal.reason], headers=headers)


def public_columns(model: type, public: type[BaseModel]) -> tuple[InstrumentedAttribute[Any], ...]:
    """The columns of ``model`` that ``public`` shows: listings and status polls skip documents and results."""
    return tuple(getattr(model, name) for name in public.model_fields if hasattr(model, name))


def first_or_404(connection: Connection, statement: Select[Any], item_id: int, what: str) -> CoreRow[Any]:
    """The first row of ``statement`` with ``:id`` = ``item_id``, else ``NOT_FOUND``."""
    row = connection.execute(statement, {"id": item_id}).first()
    if row is None:
        raise not_found(what, item_id)
    return row


def _event(state: dict[str, Any]) -> str:
    return f"event: progress\ndata: {json.dumps(state, allow_nan=False, default=str)}\n\n"


def progress_stream(
    board: ProgressBoard,
    kind: str,
    item_id: int,
    stored_state: dict[str, Any],
    max_duration_s: float,
) -> StreamingResponse:
    """``text/event-stream`` of ``progress`` events until a terminal state (or ``max_duration_s``).

    The first event is ``stored_state`` (read when the request came); later ones come from the live board.
    """

    async def events() -> AsyncIterator[str]:
        state = stored_state
        yield _event(state)
        if ProgressBoard.is_terminal(state):
            return
        seen_version = -1
        started = last_sent = time.monotonic()
        while time.monotonic() - started < max_duration_s:
            current = board.read(kind, item_id)
            if current is not None and current[0] != seen_version:
                seen_version, live = current
                yield _event({**state, **live})
                last_sent = time.monotonic()
                if ProgressBoard.is_terminal(live):
                    return
            elif time.monotonic() - last_sent > STREAM_KEEPALIVE_S:
                yield ": keep-alive\n\n"
                last_sent = time.monotonic()
            await asyncio.sleep(STREAM_POLL_S)

    return StreamingResponse(events(), media_type="text/event-stream", headers={"Cache-Control": "no-store"})
