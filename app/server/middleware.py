"""ASGI middleware: a request-body cap (413, declared or counted) and security headers on every response."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

CONTENT_SECURITY_POLICY = "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'; base-uri 'none'"
SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"x-frame-options", b"DENY"),
]


class BodyLimitMiddleware:
    """Refuse bodies over the limit with 413, however they are sent.

    A declared ``Content-Length`` over the limit is refused before anything is read; otherwise the
    body (chunked or not) is read here, counted, and handed to the app only once it is complete and
    within the limit. So the app never sees a partial body, and a framework that turns a failed body
    read into 400 (FastAPI does) cannot hide the 413. The body would be read whole anyway: every
    route takes JSON or a mesh file, never a stream.
    """

    def __init__(self, app: ASGIApp, *, default_limit_bytes: int, mesh_limit_bytes: int) -> None:
        self.app = app
        self.default_limit_bytes = default_limit_bytes
        self.mesh_limit_bytes = mesh_limit_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.mesh_limit_bytes if scope["path"].rstrip("/").endswith("/meshes") else self.default_limit_bytes
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            await self._refuse(send, limit)
            return
        chunks: list[bytes] = []
        received = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client left: let the app see it
                buffered: list[Message] = [message]
                break
            chunk = message.get("body", b"")
            received += len(chunk)
            if received > limit:
                await self._refuse(send, limit)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                buffered = [{"type": "http.request", "body": b"".join(chunks), "more_body": False}]
                break

        async def replay() -> Message:
            if buffered:
                return buffered.pop(0)
            return await receive()  # after the body: only http.disconnect (streaming responses wait for it)

        await self.app(scope, replay, send)

    @staticmethod
    async def _refuse(send: Send, limit: int) -> None:
        body = json.dumps({"detail": f"request body larger than the limit of {limit} bytes"}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"connection", b"close"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


class SecurityHeadersMiddleware:
    """Security headers on every answer; ``stop_origin()`` (once the STOP port is up) may be fetched."""

    def __init__(self, app: ASGIApp, stop_origin: Callable[[], str | None] = lambda: None) -> None:
        self.app = app
        self.stop_origin = stop_origin

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        origin = self.stop_origin()
        policy = CONTENT_SECURITY_POLICY + (f"; connect-src 'self' {origin}" if origin else "")
        headers = [(b"content-security-policy", policy.encode()), *SECURITY_HEADERS]

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *headers]}
            await send(message)

        await self.app(scope, receive, with_headers)


def describe_validation_errors(errors: list[dict[str, Any]]) -> str:
    """``body.document.material.nu: Input should be ...`` per problem; the rejected input is never echoed."""
    parts = []
    for problem in errors:
        location = ".".join(str(p) for p in problem.get("loc", ()) if not str(p).startswith(("function-", "tagged-")))
        parts.append(f"{location or 'request'}: {problem.get('msg', 'invalid')}")
    return "; ".join(parts)
