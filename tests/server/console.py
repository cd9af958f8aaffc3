"""Helpers for the console tests: fast settings, a logged-in client, the workflow steps, a live server."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from typing import Any

import httpx
import uvicorn
from fastapi.testclient import TestClient

from app.server.main import create_app
from app.server.settings import (
    ARGON2_MIN_MEMORY_KIB,
    ARGON2_MIN_TIME_COST,
    ServerSettings,
)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
ADMIN_PASSWORD = "admin-password-for-tests"
USER_PASSWORD = "user-password-for-tests"
REQUEST_TIMEOUT_S = 20.0


def fast_settings(data_dir: Path, **overrides: Any) -> ServerSettings:
    """OWASP-minimum Argon2 (the floor the settings allow), no viewer, devices 50x faster than real."""
    values: dict[str, Any] = dict(
        data_dir=data_dir,
        viewer=False,
        argon2_memory_kib=ARGON2_MIN_MEMORY_KIB,
        argon2_time_cost=ARGON2_MIN_TIME_COST,
        device_time_scale=50.0,
        solve_time_limit_s=60.0,
        login_attempts_per_minute=1000,
    )
    values.update(overrides)
    return ServerSettings(**values)


def real_rig_file(directory: Path, name: str = "bench") -> Path:
    """The shipped simulated rig's calibration as a "real" rig file (the real backend refuses any other
    purpose), for the real backend against the emulators."""
    shipped = resources.files("hardware").joinpath("rigs/simulated.toml").read_text(encoding="utf-8")
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.toml"
    path.write_text(shipped.replace('name = "simulated"', f'name = "{name}"').replace('purpose = "simulated"', 'purpose = "real"'))
    return path


def slow_scenario(edge_length_m: float = 0.0006) -> dict:
    """resist_convex on a fine mesh: a solve of several seconds (for cancel, time limit, kill)."""
    document = json.loads((EXAMPLES / "resist_convex.json").read_text())
    document["object"]["edge_length"] = edge_length_m
    return document


def wait_for(predicate, timeout_s: float = 20.0, interval_s: float = 0.02, what: str = "condition"):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class Console:
    """A client of one running app, with the admin logged in and password changed."""

    def __init__(self, client: TestClient | httpx.Client, announcements: list[str]) -> None:
        self.client = client
        self.announcements = announcements
        self.admin = self.bootstrap_admin()

    def one_time_password(self) -> str:
        line = next(a for a in self.announcements if "one-time password" in a)
        return line.split("one-time password: ")[1].split()[0]

    def login(self, username: str, password: str) -> dict[str, str]:
        response = self.client.post("/api/v1/auth/token", json={"username": username, "password": password})
        assert response.status_code == 200, response.text
        return {"Authorization": f"Bearer {response.json()['access_token']}"}

    def change_password(self, headers: dict[str, str], current: str, new: str) -> dict[str, str]:
        """The headers of the new token: a password change revokes every token of the user, this one too."""
        changed = self.client.post("/api/v1/auth/password", headers=headers, json={"current_password": current, "new_password": new})
        assert changed.status_code == 200, changed.text
        return {"Authorization": f"Bearer {changed.json()['access_token']}"}

    def bootstrap_admin(self) -> dict[str, str]:
        return self.change_password(self.login("admin", self.one_time_password()), self.one_time_password(), ADMIN_PASSWORD)

    def user(self, role: str, username: str | None = None) -> dict[str, str]:
        """Create a user of ``role`` (password changed) and return its auth headers."""
        username = username or f"{role}-{time.monotonic_ns()}"
        created = self.client.post(
            "/api/v1/users", headers=self.admin, json={"username": username, "password": USER_PASSWORD, "role": role}
        )
        assert created.status_code == 201, created.text
        return self.change_password(self.login(username, USER_PASSWORD), USER_PASSWORD, USER_PASSWORD + "-2")

    def scenario_id(self, name: str) -> int:
        listing = self.client.get("/api/v1/scenarios", headers=self.admin).json()
        return next(s["id"] for s in listing["data"] if s["name"] == name)

    def create_scenario(self, name: str, document: dict) -> int:
        response = self.client.post("/api/v1/scenarios", headers=self.admin, json={"name": name, "document": document})
        assert response.status_code == 201, response.text
        return response.json()["id"]

    def start_run(self, scenario_id: int, headers: dict[str, str] | None = None) -> httpx.Response:
        return self.client.post("/api/v1/runs", headers=headers or self.admin, json={"scenario_id": scenario_id})

    def run(self, run_id: int) -> dict:
        return self.client.get(f"/api/v1/runs/{run_id}", headers=self.admin).json()

    def wait_run(self, run_id: int, timeout_s: float = 30.0) -> dict:
        return wait_for(lambda: (r := self.run(run_id))["state"] not in ("queued", "solving") and r, timeout_s, what=f"run {run_id}")

    def solved_run(self, name: str = "resist_convex") -> int:
        response = self.start_run(self.scenario_id(name))
        assert response.status_code == 202, response.text
        run = self.wait_run(response.json()["id"])
        assert run["state"] == "solved", run
        return run["id"]

    def trajectory(self, run_id: int, **body: Any) -> dict:
        response = self.client.post(f"/api/v1/runs/{run_id}/trajectories", headers=self.admin, json=body)
        assert response.status_code == 201, response.text
        return response.json()

    def plan(self, trajectory: dict, speed_scale: float = 1.0) -> dict:
        response = self.client.get(f"/api/v1/trajectories/{trajectory['id']}/plan", headers=self.admin, params={"speed_scale": speed_scale})
        assert response.status_code == 200, response.text
        return response.json()

    def approve(
        self, trajectory: dict, headers: dict[str, str] | None = None, plan_sha256: str | None = None, speed_scale: float = 1.0
    ) -> httpx.Response:
        if plan_sha256 is None:  # the plan's hash, or any hash where there is no plan (the approval must refuse)
            response = self.client.get(
                f"/api/v1/trajectories/{trajectory['id']}/plan", headers=self.admin, params={"speed_scale": speed_scale}
            )
            plan_sha256 = response.json()["sha256"] if response.status_code == 200 else "0" * 64
        return self.client.post(
            "/api/v1/approvals",
            headers=headers or self.admin,
            json={
                "trajectory_id": trajectory["id"],
                "trajectory_sha256": trajectory["sha256"],
                "plan_sha256": plan_sha256,
                "speed_scale": speed_scale,
                "confirm": True,
            },
        )

    def rig(self) -> dict:
        return self.client.get("/api/v1/rig", headers=self.admin).json()

    def procedure(self, procedure_id: int) -> dict:
        return self.client.get(f"/api/v1/rig/procedures/{procedure_id}", headers=self.admin).json()

    def wait_procedure(self, procedure_id: int, timeout_s: float = 30.0) -> dict:
        return wait_for(
            lambda: (p := self.procedure(procedure_id))["state"] != "running" and p, timeout_s, what=f"procedure {procedure_id}"
        )

    def initialize_hand(self, headers: dict[str, str] | None = None) -> dict:
        """The operator-confirmed HI, waited for; returns the ended procedure."""
        started = self.client.post("/api/v1/rig/hand/initialize", headers=headers or self.admin, json={"confirm_fingers_move": True})
        assert started.status_code == 202, started.text
        done = self.wait_procedure(started.json()["id"])
        assert done["state"] == "succeeded", done
        return done

    def execute(
        self, approval_id: int, sha256: str, key: str | None, headers: dict[str, str] | None = None, *, initialize: bool = True
    ) -> httpx.Response:
        """POST /executions; with ``initialize`` the hand is initialised first if the rig says it is not
        (and is not stopped: then the execution is refused for the stop, which the caller expects)."""
        if initialize and not (rig := self.rig())["hand"]["initialized"] and not rig["stop_engaged"]:
            self.initialize_hand()
        extra = {"Idempotency-Key": key} if key is not None else {}
        return self.client.post(
            "/api/v1/executions",
            headers={**(headers or self.admin), **extra},
            json={"approval_id": approval_id, "trajectory_sha256": sha256},
        )

    def execution(self, execution_id: int) -> dict:
        return self.client.get(f"/api/v1/executions/{execution_id}", headers=self.admin).json()

    def wait_execution(self, execution_id: int, timeout_s: float = 30.0) -> dict:
        return wait_for(
            lambda: (e := self.execution(execution_id))["state"] != "executing" and e, timeout_s, what=f"execution {execution_id}"
        )

    def audit(self, action: str | None = None) -> list[dict]:
        params = {"limit": 1000, **({"action": action} if action else {})}
        return self.client.get("/api/v1/audit", headers=self.admin, params=params).json()["data"]


@contextmanager
def console(settings: ServerSettings) -> Iterator[Console]:
    announcements: list[str] = []
    with TestClient(create_app(settings, announce=announcements.append)) as client:
        yield Console(client, announcements)


@contextmanager
def live_server(settings: ServerSettings) -> Iterator[tuple[str, list[str]]]:
    """The app under uvicorn in a thread on 127.0.0.1 (port 0); yields (base URL, announcements)."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(256)
    port = listener.getsockname()[1]
    announcements: list[str] = []
    app = create_app(settings.model_copy(update={"port": port}), announce=announcements.append)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on", timeout_graceful_shutdown=3))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [listener]}, daemon=True)
    thread.start()
    try:
        wait_for(lambda: server.started, 30.0, what="uvicorn start")
        yield f"http://127.0.0.1:{port}", announcements
    finally:
        server.should_exit = True
        thread.join(timeout=15.0)
        listener.close()
