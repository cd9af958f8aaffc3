"""Application assembly: ``create_app(settings)`` wires services, routers, middleware and the lifespan.

Start-up order (the lifespan runs before uvicorn accepts connections): migrate, check the SQLite
durability pragmas, create the first admin if the store is empty, load the examples into an empty
store, fail runs and abort executions a crash left behind (stopping both devices first), start the
solver workers and the viewer, then announce the URLs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request, Response
from fastapi import routing as fastapi_routing
from fastapi.dependencies.models import Dependant
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Route
from starlette.types import Receive, Scope, Send

from app.server import bootstrap, migrate
from app.server.housekeeping import purge_expired
from app.server.db import check_durability, open_database
from app.server.deps import Viewer, ServicesDep
from app.server.middleware import BodyLimitMiddleware, SecurityHeadersMiddleware, describe_validation_errors
from app.server.principals import TokenCache
from app.server.ratelimit import LoginLimits
from app.server.rig import load_rig
from app.server.run_results import RunResults
from app.server.routes import approvals, audit_log, auth, executions, runs, scenarios, stop, trajectories, users
from app.server.routes import rig as rig_routes
from app.server.routes.common import refusal_response
from app.results import result_json_schema
from app.scenario import scenario_json_schema
from app.server.schemas import RESULT_DOCUMENT_SCHEMA, SCENARIO_DOCUMENT_SCHEMA, SCHEMA_MARKER, ErrorPublic, ServerInfo
from app.server.security import make_passwords
from app.server.services import LOGIN_WINDOW_S, Services
from app.server.services.refusals import Refusal
from app.server.models import utc_now
from app.server.settings import ServerSettings, get_settings
from app.server.routes.stop import audit_stop
from app.server.stop_latch import StopLatch
from app.server.stop_lane import StopLane, audit_on
from app.server.workers.execution import ExecutionManager
from app.server.workers.progress import ProgressBoard
from app.server.workers.solver import RunSolver
from app.solve_pool import SolveLimits, SolvePool

log = logging.getLogger(__name__)

API_PREFIX = "/api/v1"
VERSION = "1.0.0"
COMMON_ERRORS = ("401", "413", "422")


class ConsoleFiles(StaticFiles):
    """The console's static files. The folder is the package `app.static` (static/__init__.py lets the
    editable install map it): its Python files and caches are not the console's and are not served."""

    async def get_response(self, path: str, scope: Scope) -> Response:
        parts = path.replace("\\", "/").split("/")
        if path.endswith((".py", ".pyc")) or "__pycache__" in parts:
            raise StarletteHTTPException(status_code=404)
        return await super().get_response(path, scope)


def announce_on_stderr(message: str) -> None:
    sys.stderr.write(message + "\n")
    sys.stderr.flush()


def build_services(settings: ServerSettings) -> Services:
    database = open_database(settings.resolved_database_url)
    board = ProgressBoard()
    rig = load_rig(settings)
    pool = SolvePool(
        workers=settings.solver_workers,
        queue_size=settings.solver_queue_size,
        limits=SolveLimits(time_limit_s=settings.solve_time_limit_s, memory_limit_mb=settings.solve_memory_limit_mb),
    )
    results = RunResults(settings.data_dir, settings.results_dir)
    return Services(
        settings=settings,
        database=database,
        passwords=make_passwords(settings),
        rig=rig,
        board=board,
        solver=RunSolver(database, board, pool, results),
        executions=ExecutionManager(
            database, rig, board, settings.executions_dir, StopLatch(settings.data_dir / "stop-latch.json", rig.gate)
        ),
        login_limits=LoginLimits.for_settings(settings, LOGIN_WINDOW_S),
        tokens=TokenCache(settings.token_cache_ttl_s),
        results=results,
    )


def start_services(services: Services, announce: Callable[[str], None]) -> None:
    settings = services.settings
    settings.data_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    settings.results_dir.mkdir(exist_ok=True, mode=0o700)
    migrate.upgrade(services.database)
    pragmas = check_durability(services.database)
    log.info("database %s ready: %s", services.database.write_engine.url.render_as_string(hide_password=True), pragmas)
    bootstrap.ensure_admin(services.database, services.passwords, announce)
    purge_expired(services.database, utc_now(), settings.idempotency_ttl_s)
    if settings.load_examples:
        bootstrap.load_examples(services.database, settings.examples_dir)
    bootstrap.fail_interrupted_runs(services.database, services.results)
    services.executions.recover()
    services.solver.pool.start()
    if settings.viewer:
        from app.viewer.server import ViewerApp, ViewerConfig

        settings.viewer_saved_dir.mkdir(parents=True, exist_ok=True)
        # The viewer's Run shares the console's solve pool: its queue, workers and limits.
        services.viewer = ViewerApp(
            ViewerConfig(
                host="127.0.0.1", port=settings.viewer_port, examples_dir=settings.examples_dir, saved_dir=settings.viewer_saved_dir
            ),
            pool=services.solver.pool,
        )
    announce(f"softgrasp console: http://{settings.host}:{settings.port}/  (API {API_PREFIX}, schema {API_PREFIX}/openapi.json)")
    if services.viewer_url:
        announce(f"softgrasp viewer: {services.viewer_url}")


async def purge_periodically(services: Services) -> None:
    settings = services.settings
    while True:
        await asyncio.sleep(settings.housekeeping_interval_s)
        try:
            await asyncio.to_thread(purge_expired, services.database, utc_now(), settings.idempotency_ttl_s)
        except Exception:  # a failed purge must not end the loop; the next one retries
            log.exception("purging expired tokens and idempotency keys failed")


def start_stop_lane(services: Services, loop: asyncio.AbstractEventLoop, announce: Callable[[str], None]) -> None:
    settings = services.settings
    services.stop_lane = StopLane(
        settings.host,
        settings.stop_port,
        services.executions,
        audit_on(loop, audit_stop, services),
        allowed_origin=f"http://{settings.host}:{settings.port}",
    )
    services.stop_lane.start()
    announce(f"softgrasp STOP: POST {services.stop_lane.url}  (no token needed; also POST {API_PREFIX}/stop)")


def stop_services(services: Services) -> None:
    services.executions.shutdown(timeout_s=10.0)
    if services.stop_lane is not None:
        services.stop_lane.close()
    if services.viewer is not None:
        services.viewer.stop()
    services.solver.pool.close()
    services.results.close()
    services.rig.close()
    services.passwords.close()
    services.database.dispose()


def api_routes(app: FastAPI, kind: type = APIRoute) -> list[Any]:
    """The app's routes of ``kind``, those of included routers too (FastAPI ≥ 0.16x includes routers lazily)."""
    contexts = getattr(fastapi_routing, "iter_route_contexts", None)
    routes = list(contexts(app.routes)) if contexts is not None else list(app.routes)
    return [route for route in routes if isinstance(getattr(route, "original_route", route), kind)]


def _requires_a_user(dependant: Dependant) -> bool:
    """Whether a route's dependencies authenticate (``authenticated_user`` or a role check), not only read a token."""
    for dependency in dependant.dependencies:
        call = dependency.call
        name = getattr(call, "__qualname__", "")
        if name == "authenticated_user" or name.startswith("role_at_least.") or _requires_a_user(dependency):
            return True
    return False


def _point_at_components(node: Any) -> Any:
    """Replace each schema carrying ``SCHEMA_MARKER`` by a ``$ref`` to the component it names (keeping its description)."""
    if isinstance(node, list):
        return [_point_at_components(item) for item in node]
    if not isinstance(node, dict):
        return node
    if SCHEMA_MARKER in node:
        kept = {key: node[key] for key in ("description", "title") if key in node}
        return {"$ref": f"#/components/schemas/{node[SCHEMA_MARKER]}", **kept}
    return {key: _point_at_components(value) for key, value in node.items()}


def openapi_with_common_errors(app: FastAPI) -> Callable[[], dict[str, Any]]:
    """Every 422 is ``ErrorPublic`` (one message naming the fields); 401/413 are documented everywhere, 400 wherever there is a body.

    Also: scenario documents are the scenario models' JSON Schema (component ``ScenarioDocument``,
    cross-field rules included), result documents the result models' (``ResultDocument``; models both
    use, such as ``Material``, are one component), and a route that reads a token without requiring one
    (STOP) says its security is optional (``[{}, {"HTTPBearer": []}]``).
    """

    def build() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = get_openapi(title=app.title, version=app.version, routes=app.routes, description=app.description)
        schema = _point_at_components(schema)
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        components["ErrorPublic"] = ErrorPublic.model_json_schema()
        documents = {
            SCENARIO_DOCUMENT_SCHEMA: (
                scenario_json_schema,
                'a scenario document ("schema": 1, see docs/reference/scenario-format.md): '
                "2D (analysis frictional or fixed_contacts) or 3D pickup",
            ),
            RESULT_DOCUMENT_SCHEMA: (
                result_json_schema,
                'a result document (see docs/reference/scenario-format.md and result-files.md): "schema" 2, the summary of a run '
                "solved by this console (its frames' fields: GET /runs/{run_id}/frames/{k}), or 1, fields inline (runs solved before); "
                "one of the three analyses, told apart by analysis",
            ),
        }
        for name, (json_schema, description) in documents.items():
            document, definitions = json_schema(ref_template="#/components/schemas/{model}")
            clashes = sorted(key for key in set(definitions) & set(components) if definitions[key] != components[key])
            if clashes:
                raise RuntimeError(f"{name} models named like other API schemas: {clashes}")
            components.update(definitions)
            components[name] = {"title": name, **document, "description": description}
        optional_auth = {
            (method.lower(), route.path_format)
            for route in api_routes(app)
            for method in route.methods
            if not _requires_a_user(route.dependant)
        }
        for path, operations in schema.get("paths", {}).items():
            for method, operation in operations.items():
                if (method, path) in optional_auth and operation.get("security") and {} not in operation["security"]:
                    operation["security"] = [{}, *operation["security"]]
                responses = operation.setdefault("responses", {})
                error = {"content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorPublic"}}}}
                for code in COMMON_ERRORS:
                    if code == "401" and path.endswith("/auth/token"):
                        continue
                    responses[code] = {"description": "error", **error}
                if "requestBody" in operation:
                    responses["400"] = {"description": "the body could not be parsed (e.g. not UTF-8)", **error}
        schema["components"]["schemas"].pop("HTTPValidationError", None)
        schema["components"]["schemas"].pop("ValidationError", None)
        app.openapi_schema = schema
        return schema

    return build


class ApiFallback:
    """An API path no route took: unknown → 404; known but another method → 405 with ``Allow``;
    ``OPTIONS`` → 204 with ``Allow``. No CORS headers: the console is served from the API's own
    origin, so a cross-origin page gets no permission from a preflight."""

    def __init__(self, app: FastAPI) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        request = Request(scope, receive)
        path, root = scope["path"], scope.get("root_path", "")
        path = path[len(root) :] if root and path.startswith(root) else path  # as the routes match it
        allowed = sorted(
            {method for route in api_routes(self.app, Route) if route.methods and route.path_regex.match(path) for method in route.methods}
        )
        response: Response
        if not allowed:
            response = JSONResponse({"detail": f"no API path {path}"}, status_code=404)
        elif request.method == "OPTIONS":
            response = Response(status_code=204, headers={"Allow": ", ".join([*allowed, "OPTIONS"])})
        else:
            allow = ", ".join([*allowed, "OPTIONS"])
            response = JSONResponse(
                {"detail": f"method {request.method} not allowed here; allowed: {allow}"}, status_code=405, headers={"Allow": allow}
            )
        await response(scope, receive, send)


def create_app(
    settings: ServerSettings | None = None,
    *,
    announce: Callable[[str], None] = announce_on_stderr,
    after_start: Callable[[], None] = lambda: None,
) -> FastAPI:
    """The console's ASGI app; ``after_start`` runs once the services are up, before the first request."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        services = build_services(settings)
        app.state.services = services
        housekeeping: asyncio.Task[None] | None = None
        try:
            start_services(services, announce)
            start_stop_lane(services, asyncio.get_running_loop(), announce)
            app.state.stop_origin = services.stop_lane.origin if services.stop_lane else None
            after_start()
            housekeeping = asyncio.create_task(purge_periodically(services))
            yield
        finally:
            if housekeeping is not None:
                housekeeping.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await housekeeping
            stop_services(services)

    app = FastAPI(
        title="softgrasp operator console",
        version=VERSION,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        openapi_url=f"{API_PREFIX}/openapi.json",
        description="Scenarios, solver runs, trajectories, approvals and executions on the configured rig. "
        "Bearer tokens from POST /api/v1/auth/token; roles viewer < planner < operator < admin. "
        "OPTIONS on an API path answers 204 with Allow, another undeclared method 405 with Allow; no CORS "
        "(the console is same-origin). Bodies over the limit are 413 whether sent with Content-Length or chunked.",
    )
    # Settings live on the app, not in dependency_overrides: any override makes FastAPI re-analyse
    # every dependency of every request (a third of the CPU time per request, measured).
    app.state.settings = settings
    for module in (auth, users, scenarios, runs, trajectories, approvals, executions, rig_routes, stop, audit_log):
        app.include_router(module.router, prefix=API_PREFIX)

    @app.get(f"{API_PREFIX}/info", response_model=ServerInfo, tags=["info"])
    async def info(user: Viewer, services: ServicesDep) -> ServerInfo:
        return ServerInfo(
            version=VERSION,
            rig=services.rig.name,
            backend=services.settings.backend,
            viewer_url=services.viewer_url,
            database=services.database.write_engine.dialect.name,
        )

    app.add_exception_handler(Refusal, refusal_response)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, error: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": describe_validation_errors(list(error.errors()))}, status_code=422)

    app.openapi = openapi_with_common_errors(app)  # type: ignore[method-assign]
    # After every API route: what under /api/ none of them matched is answered here, never by the
    # console's static files (which would say 405 "GET, HEAD" for any other method on an API path).
    app.router.add_route("/api/{rest:path}", ApiFallback(app), include_in_schema=False)  # type: ignore[arg-type]
    app.mount("/", ConsoleFiles(directory=settings.static_dir, html=True), name="console")
    app.add_middleware(BodyLimitMiddleware, default_limit_bytes=settings.max_body_bytes, mesh_limit_bytes=settings.max_mesh_bytes)
    app.add_middleware(SecurityHeadersMiddleware, stop_origin=lambda: getattr(app.state, "stop_origin", None))
    return app
