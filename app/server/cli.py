"""`softgrasp serve` and `softgrasp user add`: argument parsing lives in app.cli, the work here."""

from __future__ import annotations

import argparse
import gc
import getpass
import logging
import socket
import sys
from pathlib import Path

from pydantic import ValidationError
from sqlalchemy.exc import IntegrityError

from app.server.settings import ServerSettings, SettingsError, is_loopback

log = logging.getLogger(__name__)


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 = any free port, printed)")
    parser.add_argument(
        "--stop-port",
        type=int,
        default=None,
        help="STOP's own listener (POST /stop, no token; default: port + 1, or any free port with --port 0)",
    )
    parser.add_argument("--data", type=Path, help="data folder (default $XDG_DATA_HOME/softgrasp/server)")
    parser.add_argument("--database-url", help="SQLAlchemy URL of a server database, e.g. postgresql+psycopg://user@host/db")
    parser.add_argument("--allow-non-loopback", action="store_true", help="allow --host to be a non-loopback address (logs a warning)")
    parser.add_argument("--backend", choices=("simulated", "real"), default="simulated", help="devices (default simulated)")
    parser.add_argument(
        "--rig",
        type=Path,
        help="rig calibration TOML (simulated backend: default hardware/rigs/simulated.toml; "
        'real backend: required, a measured rig\'s file with purpose = "real")',
    )
    parser.add_argument("--adept-host", help="Cobra V+ server host (real backend; an emulator's 127.0.0.1)")
    parser.add_argument("--adept-motion-port", type=int, help="Cobra MOTION port (default from the facts file)")
    parser.add_argument("--adept-system-port", type=int, help="Cobra SYSTEM port (default from the facts file)")
    parser.add_argument("--barrett-port", help="Barrett Hand serial port (real backend), e.g. /dev/ttyUSB0 or an emulator pty")
    parser.add_argument("--time-scale", type=float, default=1.0, help="device time scale (>1 only on the simulated backend)")
    parser.add_argument("--no-viewer", action="store_true", help="do not start the viser viewer")
    parser.add_argument("--viewer-port", type=int, default=0, help="viewer port (default 0 = any free port, printed)")
    parser.add_argument("--solve-time-limit", type=float, default=300.0, help="seconds before a solve is killed (default 300)")


def add_database_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, help="data folder (default $XDG_DATA_HOME/softgrasp/server)")
    parser.add_argument("--database-url", help="SQLAlchemy URL of a server database")


def _settings(values: dict) -> ServerSettings | None:
    try:
        return ServerSettings(**{k: v for k, v in values.items() if v is not None})
    except ValidationError as error:
        for problem in error.errors():
            where = ".".join(str(p) for p in problem["loc"])
            print(f"softgrasp: {where + ': ' if where else ''}{problem['msg']}", file=sys.stderr)
        return None


def freeze_start_up_objects() -> None:
    """Move everything alive after start-up (modules, numpy/scipy, schemas, services) out of the collector's reach.

    Requests in flight survive young collections, so the oldest generation fills and Python runs a
    full collection every second or two under load; each one scanned the whole start-up heap and
    paused the server ~105 ms (15 pauses in 20 s of load, measured), a large part of the console's
    p99. Frozen, a full collection scans only what requests created.
    """
    gc.collect()
    gc.freeze()


# The STOP port's threads need the GIL from the busy event loop several times per STOP; Python hands it
# over only every switch interval (5 ms by default), which made up most of a loaded STOP's p99.
STOP_SWITCH_INTERVAL_S = 0.001


def run_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from app.server.main import create_app

    if not is_loopback(args.host) and args.allow_non_loopback:
        log.warning("binding the operator console to non-loopback address %s: anyone who can reach it may try to log in", args.host)
    settings = _settings(
        {
            "data_dir": args.data,
            "database_url": args.database_url,
            "host": args.host,
            "port": args.port,
            "stop_port": args.stop_port if args.stop_port is not None else (args.port + 1 if 0 < args.port < 65535 else 0),
            "allow_non_loopback": args.allow_non_loopback,
            "backend": args.backend,
            "rig_file": args.rig,
            "adept_host": args.adept_host,
            "adept_motion_port": args.adept_motion_port,
            "adept_system_port": args.adept_system_port,
            "barrett_port": args.barrett_port,
            "device_time_scale": args.time_scale,
            "viewer": not args.no_viewer,
            "viewer_port": args.viewer_port,
            "solve_time_limit_s": args.solve_time_limit,
        }
    )
    if settings is None:
        return 2
    from app.server.rig import load_checked_calibration

    try:
        load_checked_calibration(settings)  # refused here in one line, not as a traceback from the lifespan
    except SettingsError as error:
        print(f"softgrasp: {error}", file=sys.stderr)
        return 2
    family = socket.AF_INET6 if ":" in args.host else socket.AF_INET
    listener = socket.socket(family, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        listener.bind((args.host, args.port))
    except OSError as error:
        print(f"softgrasp: cannot listen on {args.host}:{args.port}: {error.strerror or error}", file=sys.stderr)
        return 2
    listener.listen(256)
    settings = settings.model_copy(update={"port": listener.getsockname()[1]})

    def announce(message: str) -> None:
        print(message, flush=True)

    app = create_app(settings, announce=announce, after_start=freeze_start_up_objects)
    sys.setswitchinterval(STOP_SWITCH_INTERVAL_S)
    # proxy_headers off: uvicorn would otherwise take X-Forwarded-For from any local process as the
    # client address, and the audit log records that address.
    config = uvicorn.Config(
        app,
        loop="uvloop",
        http="httptools",
        proxy_headers=False,
        log_level="info" if args.verbose else "warning",
        lifespan="on",
        timeout_graceful_shutdown=5,
        access_log=bool(args.verbose),
    )
    uvicorn.Server(config).run(sockets=[listener])
    return 0


def run_user_add(args: argparse.Namespace) -> int:
    from app.server import migrate
    from app.server.audit import audit
    from app.server.db import open_database
    from app.server.models import User
    from app.server.schemas import UserCreate
    from app.server.security import make_passwords

    settings = _settings({"data_dir": args.data, "database_url": args.database_url})
    if settings is None:
        return 2
    password = sys.stdin.readline().rstrip("\n") if args.password_stdin else getpass.getpass(f"password for {args.username}: ")
    try:
        body = UserCreate(username=args.username, password=password, role=args.role)
    except ValidationError as error:
        for problem in error.errors():
            print(f"softgrasp: {'.'.join(str(p) for p in problem['loc'])}: {problem['msg']}", file=sys.stderr)
        return 2
    settings.data_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    database = open_database(settings.resolved_database_url)
    try:
        migrate.upgrade(database)
        with database.write_sessions.begin() as session:
            user = User(username=body.username, password_hash=make_passwords(settings).hash(body.password), role=body.role)
            session.add(user)
            session.flush()
            audit(
                session,
                "user.create",
                actor=None,
                actor_name="softgrasp user add",
                target_type="user",
                target_id=user.id,
                username=body.username,
                role=body.role,
            )
    except IntegrityError:
        print(f"softgrasp: user {body.username!r} exists (usernames are compared ignoring case and width)", file=sys.stderr)
        return 1
    finally:
        database.dispose()
    print(f"softgrasp: user {body.username!r} ({body.role}) created", flush=True)
    return 0
