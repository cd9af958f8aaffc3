"""STOP's own listener: ``POST /stop`` on a port of its own, served by threads of its own.

The console's event loop serves every other request; when it is saturated (50 readers, a login
flood) a STOP sent to it waits its turn behind all of them. This listener has its own socket and
threads, so a STOP is accepted, latched and answered while the event loop is busy (the GIL hands
over within the switch interval). It answers only ``POST /stop`` (and its CORS preflight, for the
web console on the main port): no token is needed; one that comes along names the user in the
audit row, which the main loop writes after the answer. At most ``MAX_CONNECTIONS`` connections
are served at once; beyond that a connection is closed unanswered, so a flood on this port
cannot exhaust threads.
"""

from __future__ import annotations

import asyncio
import json
import logging
import socket
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from app.server.workers.execution import ExecutionManager, StopOutcome

log = logging.getLogger(__name__)

MAX_CONNECTIONS = 16
REQUEST_TIMEOUT_S = 5.0
MAX_BODY_BYTES = 1024

Audit = Callable[[StopOutcome, str, "str | None"], None]


def stop_answer(outcome: StopOutcome) -> dict[str, Any]:
    """The body of every STOP answer, on either port (``StopPublic``)."""
    return {
        "stop_id": outcome.record.stop_id,
        "stopped_execution_ids": outcome.stopped_execution_ids,
        "devices_stopped": outcome.devices_stopped,
        "latch_durable": outcome.latch_durable,
    }


class StopLane:
    """``StopLane(host, port, manager, audit, allowed_origin)``; ``start()`` binds, ``url`` tells where."""

    def __init__(self, host: str, port: int, manager: ExecutionManager, audit: Audit, allowed_origin: str) -> None:
        self.manager = manager
        self.audit = audit
        self.allowed_origin = allowed_origin
        self._slots = threading.BoundedSemaphore(MAX_CONNECTIONS)
        self._server = _Server((host, port), _handler_for(self))
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.2}, name="stop-lane", daemon=True)

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}/stop"

    @property
    def origin(self) -> str:
        return self.url.removesuffix("/stop")

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5.0)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 64

    def __init__(self, address: tuple[str, int], handler: type[BaseHTTPRequestHandler]) -> None:
        self.address_family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        super().__init__(address, handler)


def _handler_for(lane: StopLane) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        timeout = REQUEST_TIMEOUT_S
        server_version = "softgrasp-stop"
        sys_version = ""
        protocol_version = "HTTP/1.1"
        disable_nagle_algorithm = True  # headers and body are two writes: no 40 ms delayed-ACK stall

        def setup(self) -> None:
            self.admitted = lane._slots.acquire(blocking=False)
            super().setup()

        def handle(self) -> None:
            if not self.admitted:
                log.warning("stop lane: more than %d connections at once; closing one from %s", MAX_CONNECTIONS, self.client_address[0])
                self.close_connection = True
                return
            super().handle()

        def finish(self) -> None:
            try:
                super().finish()
            finally:
                if self.admitted:
                    lane._slots.release()

        def do_POST(self) -> None:  # noqa: N802 - the http.server convention
            if self.path.split("?", 1)[0] != "/stop":
                self._answer(404, {"detail": "this port answers POST /stop only"})
                return
            length = self.headers.get("Content-Length")
            if length is not None and (not length.isdigit() or int(length) > MAX_BODY_BYTES):
                self._answer(413, {"detail": f"a STOP needs no body (at most {MAX_BODY_BYTES} bytes)"})
                return
            if length:
                self.rfile.read(int(length))
            client = self.client_address[0]
            outcome = lane.manager.stop_now(client)
            self._answer(200, stop_answer(outcome))
            lane.audit(outcome, client, self.headers.get("Authorization"))

        def do_OPTIONS(self) -> None:  # noqa: N802
            self.send_response(204)
            self._cors()
            self.send_header("Access-Control-Allow-Methods", "POST")
            self.send_header("Access-Control-Allow-Headers", "Authorization")
            self.send_header("Access-Control-Max-Age", "600")
            self.send_header("Content-Length", "0")
            self.end_headers()

        def do_GET(self) -> None:  # noqa: N802
            self._answer(405, {"detail": "POST /stop"}, allow="POST")

        def _cors(self) -> None:
            if self.headers.get("Origin") == lane.allowed_origin:
                self.send_header("Access-Control-Allow-Origin", lane.allowed_origin)
                self.send_header("Vary", "Origin")

        def _answer(self, status: int, body: dict[str, Any], allow: str | None = None) -> None:
            data = json.dumps(body).encode()
            self.send_response(status)
            self._cors()
            if allow:
                self.send_header("Allow", allow)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(data)
            self.wfile.flush()

        def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the base class' name
            log.debug("stop lane %s: " + format, self.client_address[0], *args)

    return Handler


def audit_on(loop: asyncio.AbstractEventLoop, audit: Callable[..., Any], *context: Any) -> Audit:
    """An ``Audit`` that runs the coroutine ``audit(*context, outcome, client, authorization)`` on ``loop``."""

    def schedule(outcome: StopOutcome, client: str, authorization: str | None) -> None:
        asyncio.run_coroutine_threadsafe(audit(*context, outcome, client, authorization), loop)

    return schedule
