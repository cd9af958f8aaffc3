"""Helpers shared by the resource routers: 404 lookups, column selection and server-sent progress streams."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from typing import Annotated, Any, TypeVar

from fastapi import HTTPException, Path, status
from fastapi.responses import StreamingResponse
from pydantic import BaseModel
from sqlalchemy import Connection, Row as CoreRow, Select
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import InstrumentedAttribute

from app.server.workers.progress import ProgressBoard

Row = TypeVar("Row")
PathId = Annotated[int, Path(ge=1, le=2**53)]
STREAM_POLL_S = 0.05
STREAM_KEEPALIVE_S = 10.0


def get_or_404(session: Session, model: type[Row], item_id: int, what: str) -> Row:
    row = session.get(model, item_id)
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"{what} {item_id} not found")
    return row


def public_columns(model: type, public: type[BaseModel]) -> tuple[InstrumentedAttribute[Any], ...]:
    """The columns of ``model`` that ``public`` shows: listings and status polls skip documents and results."""
    return tuple(getattr(model, name) for name in public.model_fields if hasattr(model, name))


def first_or_404(connection: Connection, statement: Select[Any], item_id: int, what: str) -> CoreRow[Any]:
    """The first row of ``statement`` with ``:id`` = ``item_id``, else 404."""
    row = connection.execute(statement, {"id": item_id}).first()
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"{what} {item_id} not found")
    return row


def _event(state: dict[str, Any]) -> str:
    return f"event: progress\ndata: {json.dumps(state, allow_nan=False, default=str)}\n\n"


def progress_stream(
    board: ProgressBoard, kind: str, item_id: int, stored_state: dict[str, Any], max_duration_s: float,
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
