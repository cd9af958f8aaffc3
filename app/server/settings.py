"""Server settings: one validated, immutable object; unsafe values are refused, not corrected.

``get_settings()`` reads ``SOFTGRASP_*`` environment variables; ``create_app(settings)`` keeps the
settings it is given (or those) on ``app.state``, where the ``SettingsDep`` dependency finds them;
tests pass their own settings to ``create_app``.
"""

from __future__ import annotations

import ipaddress
import os
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.resources import examples_root, static_root

Backend = Literal["simulated", "real"]

# OWASP password storage minimums for Argon2id: m = 19 MiB, t = 2, p = 1.
ARGON2_MIN_MEMORY_KIB = 19 * 1024
ARGON2_MIN_TIME_COST = 2


class SettingsError(ValueError):
    """The settings are unsafe or inconsistent; the message names the setting."""


def default_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "softgrasp" / "server"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ServerSettings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    data_dir: Path = Field(default_factory=default_data_dir)
    database_url: str | None = None
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    stop_port: int = Field(default=0, ge=0, le=65535, description="STOP's own listener (0: any free port; `serve` uses port + 1)")
    allow_non_loopback: bool = False
    load_examples: bool = True
    examples_dir: Path = Field(default_factory=examples_root)
    static_dir: Path = Field(default_factory=static_root)

    token_ttl_s: float = Field(default=8 * 3600, gt=0, le=7 * 24 * 3600)
    # How long a token's user may be answered from memory (see app/server/principals.py); 0 disables.
    token_cache_ttl_s: float = Field(default=2.0, ge=0, le=10)
    approval_ttl_s: float = Field(default=600, gt=0, le=24 * 3600)
    idempotency_ttl_s: float = Field(default=24 * 3600, ge=24 * 3600)
    argon2_memory_kib: int = 64 * 1024
    argon2_time_cost: int = 3
    argon2_parallelism: int = Field(default=1, ge=1, le=16)
    # Failed logins per minute (sliding window) per username, and per client address whatever the username.
    login_attempts_per_minute: int = Field(default=5, ge=1, le=1000)
    login_attempts_per_address_per_minute: int = Field(default=20, ge=1, le=10000)
    # Argon2 runs on a pool of its own (see app/server/security.py); beyond max_pending running or
    # queued hashes a login, password change or user creation gets 429 at once.
    password_hash_workers: int = Field(default=1, ge=1, le=4)
    password_hash_max_pending: int = Field(default=4, ge=1, le=64)

    solver_workers: int = Field(default=1, ge=1, le=16)
    solver_queue_size: int = Field(default=4, ge=0, le=1000)
    solve_time_limit_s: float = Field(default=300.0, gt=0, le=24 * 3600)
    solve_memory_limit_mb: int = Field(default=2048, ge=256)

    max_body_bytes: int = Field(default=2 * 1024 * 1024, ge=1024, le=256 * 1024 * 1024)
    max_mesh_bytes: int = Field(default=8 * 1024 * 1024, ge=1024, le=256 * 1024 * 1024)
    max_mesh_faces: int = Field(default=200_000, ge=1, le=10_000_000)

    backend: Backend = "simulated"
    rig_file: Path | None = None
    adept_host: str | None = None
    adept_motion_port: int | None = Field(default=None, ge=1, le=65535)
    adept_system_port: int | None = Field(default=None, ge=1, le=65535)
    barrett_port: str | None = None
    device_time_scale: float = Field(default=1.0, ge=1.0, le=1000.0)
    trajectory_speed_max_m_s: float = Field(default=0.05, gt=0, le=0.25)

    viewer: bool = True
    viewer_port: int = Field(default=0, ge=0, le=65535)
    sse_max_duration_s: float = Field(default=900.0, gt=0)
    # Expired tokens and idempotency keys are purged at start-up and then this often.
    housekeeping_interval_s: float = Field(default=3600.0, ge=1.0, le=86400.0)

    @model_validator(mode="after")
    def _refuse_unsafe(self) -> ServerSettings:
        if not is_loopback(self.host) and not self.allow_non_loopback:
            raise SettingsError(
                f"host: {self.host!r} is not a loopback address; binding it needs allow_non_loopback "
                "(--allow-non-loopback) because the console drives hardware"
            )
        if self.argon2_memory_kib < ARGON2_MIN_MEMORY_KIB or self.argon2_time_cost < ARGON2_MIN_TIME_COST:
            raise SettingsError(
                f"argon2_memory_kib/argon2_time_cost: {self.argon2_memory_kib} KiB, t={self.argon2_time_cost} is below "
                f"the OWASP minimum {ARGON2_MIN_MEMORY_KIB} KiB, t={ARGON2_MIN_TIME_COST}"
            )
        if self.backend == "real" and (not self.adept_host or not self.barrett_port):
            raise SettingsError("backend: 'real' needs adept_host (--adept-host) and barrett_port (--barrett-port)")
        if self.backend == "real" and self.rig_file is None:
            raise SettingsError(
                "rig_file: the real backend needs the real rig's calibration file (--rig); it never falls back to the simulated rig"
            )
        if self.backend == "real" and self.device_time_scale != 1.0:
            raise SettingsError(
                f"device_time_scale: {self.device_time_scale} would shorten every device timeout; the real backend runs in real time (1.0)"
            )
        return self

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite+pysqlite:///{self.data_dir / 'softgrasp.sqlite3'}"

    @property
    def is_sqlite(self) -> bool:
        return self.resolved_database_url.startswith("sqlite")

    @property
    def executions_dir(self) -> Path:
        return self.data_dir / "executions"

    @property
    def results_dir(self) -> Path:
        """Where solved runs keep their results: `run-<id>.json` (the summary) and `run-<id>.h5` (its store)."""
        return self.data_dir / "results"

    @property
    def viewer_saved_dir(self) -> Path:
        return self.data_dir / "viewer_scenarios"


ENVIRONMENT_PREFIX = "SOFTGRASP_"


@lru_cache
def get_settings() -> ServerSettings:
    """Settings from ``SOFTGRASP_<FIELD>`` environment variables (e.g. ``SOFTGRASP_DATA_DIR``)."""
    values = {
        name: os.environ[ENVIRONMENT_PREFIX + name.upper()]
        for name in ServerSettings.model_fields
        if ENVIRONMENT_PREFIX + name.upper() in os.environ
    }
    return ServerSettings.model_validate(values)
