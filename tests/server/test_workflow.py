"""The approval/execution state machine, idempotency, one execution per rig, stop, the audit trail."""

from __future__ import annotations

import sqlite3
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

from tests.server.console import Console, console, fast_settings, live_server, wait_for


@pytest.fixture
def approved(app_console):
    run_id = app_console.solved_run()
    trajectory = app_console.trajectory(run_id, mode="per_interval", speed_m_s=0.01)
    approval = app_console.approve(trajectory)
    assert approval.status_code == 201, approval.text
    return trajectory, approval.json()


def test_trajectory_hash_and_report(app_console):
    run_id = app_console.solved_run()
    trajectory = app_console.trajectory(run_id, mode="per_interval", speed_m_s=0.01)
    # one segment per interval between the example's frames (squeeze and resistance: 32)
    assert trajectory["valid"] and trajectory["report"]["segment_count"] == 32 and trajectory["report"]["duration_s"] > 0
    canonical = app_console.client.get(f"/api/v1/trajectories/{trajectory['id']}/canonical", headers=app_console.admin).json()
    import hashlib
    import json

    text = json.dumps(canonical, sort_keys=True, separators=(",", ":"))
    assert hashlib.sha256(text.encode()).hexdigest() == trajectory["sha256"]
    again = app_console.client.post(f"/api/v1/runs/{run_id}/trajectories", headers=app_console.admin, json={"speed_m_s": 0.01})
    assert again.json()["id"] == trajectory["id"]
    straight = app_console.trajectory(run_id, mode="straightened", speed_m_s=0.01)
    assert straight["sha256"] != trajectory["sha256"] and straight["report"]["segment_count"] == 1


def test_no_trajectory_from_a_result_without_one_or_an_unsolved_run(app_console):
    run_id = app_console.solved_run("fixed_contacts")
    response = app_console.client.post(f"/api/v1/runs/{run_id}/trajectories", headers=app_console.admin, json={})
    assert response.status_code == 409 and "trajectories" in response.json()["detail"]
    assert app_console.client.post("/api/v1/runs/999/trajectories", headers=app_console.admin, json={}).status_code == 404


@pytest.mark.parametrize(("field", "value"), [("speed_m_s", 1e-310), ("accel_m_s2", 5e-324), ("speed_m_s", 0.0)])
def test_a_speed_or_acceleration_too_small_to_give_a_duration_is_a_422_naming_it(app_console, field, value):
    """Found by the stateful schemathesis run: a denormal speed reached the planner and divided by zero (500)."""
    run_id = app_console.solved_run()
    response = app_console.client.post(f"/api/v1/runs/{run_id}/trajectories", headers=app_console.admin, json={field: value})
    assert response.status_code == 422 and field in response.json()["detail"]


def test_nobody_approves_an_invalid_trajectory_or_a_wrong_hash(app_console):
    run_id = app_console.solved_run()
    too_fast = app_console.trajectory(run_id, speed_m_s=0.2)
    assert not too_fast["valid"] and any(v["limit"] == "speed cap" for v in too_fast["report"]["violations"])
    refused = app_console.approve(too_fast)
    assert refused.status_code == 409 and "fails validation" in refused.json()["detail"]
    good = app_console.trajectory(run_id, speed_m_s=0.01)
    wrong = app_console.approve({**good, "sha256": "0" * 64})
    assert wrong.status_code == 409 and "not the hash" in wrong.json()["detail"]
    assert app_console.approve({**good, "id": 999}).status_code == 404
    unconfirmed = app_console.client.post(
        "/api/v1/approvals",
        headers=app_console.admin,
        json={"trajectory_id": good["id"], "trajectory_sha256": good["sha256"], "confirm": False},
    )
    assert unconfirmed.status_code == 422
    assert [a["outcome"] for a in app_console.audit("approval.create")] == ["refused"] * 3


def test_execute_requires_key_matching_hash_live_approval(app_console, approved):
    trajectory, approval = approved
    sha = trajectory["sha256"]
    assert app_console.execute(approval["id"], sha, None).status_code == 422  # Idempotency-Key is a required header
    assert app_console.execute(999, sha, "k-missing").status_code == 404
    mismatch = app_console.execute(approval["id"], "f" * 64, "k-mismatch")
    assert mismatch.status_code == 409 and "not" in mismatch.json()["detail"]
    assert app_console.client.get("/api/v1/executions", headers=app_console.admin).json()["count"] == 0
    started = app_console.execute(approval["id"], sha, "k-1")
    assert started.status_code == 201 and started.json()["state"] == "executing"
    replayed = app_console.execute(approval["id"], sha, "k-1")
    assert replayed.status_code == 201 and replayed.json() == started.json() and replayed.headers["Idempotent-Replayed"] == "true"
    other_body = app_console.execute(approval["id"], "e" * 64, "k-1")
    assert other_body.status_code == 422 and "different request" in other_body.json()["detail"]
    done = app_console.wait_execution(started.json()["id"])
    assert done["state"] == "succeeded" and done["segments_completed"] == trajectory["report"]["segment_count"]
    reused = app_console.execute(approval["id"], sha, "k-2")
    assert reused.status_code == 409 and "already used" in reused.json()["detail"]
    outcomes = [a["outcome"] for a in app_console.audit("execution.start")]
    assert outcomes.count("ok") == 1 and outcomes.count("refused") == 4  # the missing header never reaches the route


def test_revoked_and_expired_approvals_are_refused(tmp_path):
    with console(fast_settings(tmp_path / "data", approval_ttl_s=1.0)) as running:
        trajectory = running.trajectory(running.solved_run(), speed_m_s=0.01)
        first = running.approve(trajectory).json()
        assert running.approve(trajectory).status_code == 409  # one live approval per trajectory
        revoked = running.client.post(f"/api/v1/approvals/{first['id']}/revoke", headers=running.admin)
        assert revoked.status_code == 200 and revoked.json()["revoked_by"] == "admin" and not revoked.json()["active"]
        assert running.execute(first["id"], trajectory["sha256"], "k-revoked").status_code == 409
        second = running.approve(trajectory).json()
        assert second["approved_by"] == "admin"
        wait_for(
            lambda: not running.client.get(f"/api/v1/approvals/{second['id']}", headers=running.admin).json()["active"], 3.0, what="expiry"
        )
        expired = running.execute(second["id"], trajectory["sha256"], "k-expired")
        assert expired.status_code == 409 and "expired" in expired.json()["detail"]
        assert running.client.get("/api/v1/executions", headers=running.admin).json()["count"] == 0


def test_one_execution_per_rig_and_stop_aborts_it(tmp_path):
    with console(fast_settings(tmp_path / "data", device_time_scale=4.0)) as running:
        run_id = running.solved_run()
        slow = running.trajectory(run_id, speed_m_s=0.005)
        other = running.trajectory(run_id, speed_m_s=0.006)
        first = running.execute(running.approve(slow).json()["id"], slow["sha256"], "a").json()
        approval = running.approve(other).json()
        busy = running.execute(approval["id"], other["sha256"], "b")
        assert busy.status_code == 409 and "busy" in busy.json()["detail"]
        viewer = running.user("viewer")
        began = time.perf_counter()
        stopped = running.client.post("/api/v1/stop", headers=viewer)
        assert time.perf_counter() - began < 1.0
        assert stopped.status_code == 200 and stopped.json()["stopped_execution_ids"] == [first["id"]]
        done = running.wait_execution(first["id"], timeout_s=10)
        assert done["state"] == "aborted" and done["detail"].startswith("stopped by STOP #1 at ")
        events = running.client.get(f"/api/v1/executions/{first['id']}/events", headers=running.admin).text
        assert '"state": "aborted"' in events
        latched = running.execute(approval["id"], other["sha256"], "c")
        assert latched.status_code == 409 and "STOP #1" in latched.json()["detail"]
        assert running.client.post("/api/v1/stop/clear", headers=running.admin, json={"reason": "checked"}).status_code == 200
        assert running.execute(approval["id"], other["sha256"], "c").status_code == 201
        assert [a["actor_name"] for a in running.audit("stop")][:1] != ["admin"]


def test_hundred_concurrent_duplicate_executes_start_exactly_one(tmp_path):
    """Goal #4 at its stated size: 100 simultaneous executes with one Idempotency-Key."""
    clients = 100
    data = tmp_path / "data"
    with live_server(fast_settings(data)) as (url, announcements):
        limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
        with httpx.Client(base_url=url, timeout=30.0, limits=limits) as client:
            running = Console(client, announcements)
            trajectory = running.trajectory(running.solved_run(), speed_m_s=0.01)
            approval = running.approve(trajectory).json()
            running.initialize_hand()
            barrier = threading.Barrier(clients)

            def call(_: int) -> httpx.Response:
                barrier.wait(timeout=10)
                return running.execute(approval["id"], trajectory["sha256"], "same-key", initialize=False)

            with ThreadPoolExecutor(clients) as pool:
                responses = list(pool.map(call, range(clients)))
            codes = [r.status_code for r in responses]
            assert set(codes) <= {201, 409}, codes
            fresh = [r for r in responses if r.status_code == 201 and r.headers.get("Idempotent-Replayed") != "true"]
            replays = [r for r in responses if r.headers.get("Idempotent-Replayed") == "true"]
            assert len(fresh) == 1
            assert len(replays) + codes.count(409) == clients - 1
            assert {r.json()["id"] for r in replays} <= {fresh[0].json()["id"]}
            assert client.get("/api/v1/executions", headers=running.admin).json()["count"] == 1
            running.wait_execution(fresh[0].json()["id"])
            # One hardware start: the execution manager opens one device log per started execution.
            assert [p.name for p in (data / "executions").glob("execution-*.jsonl")] == [f"execution-{fresh[0].json()['id']}.jsonl"]
            other = running.execute(approval["id"], "a" * 64, "same-key")
            assert other.status_code == 422


def test_concurrent_approvals_of_one_trajectory_create_exactly_one(tmp_path):
    with live_server(fast_settings(tmp_path / "data")) as (url, announcements):
        with httpx.Client(base_url=url, timeout=20.0) as client:
            running = Console(client, announcements)
            trajectory = running.trajectory(running.solved_run(), speed_m_s=0.01)
            barrier = threading.Barrier(20)

            def call(_: int) -> int:
                barrier.wait(timeout=10)
                return running.approve(trajectory).status_code

            with ThreadPoolExecutor(20) as pool:
                codes = list(pool.map(call, range(20)))
            assert sorted(codes) == [201] + [409] * 19


def test_audit_rows_cannot_be_updated_or_deleted(app_console):
    assert app_console.audit()
    path = app_console.client.app.state.services.settings.data_dir / "softgrasp.sqlite3"
    connection = sqlite3.connect(path)
    try:
        for statement in ("UPDATE audit_events SET outcome = 'ok'", "DELETE FROM audit_events"):
            with pytest.raises(sqlite3.IntegrityError, match="append-only"):
                connection.execute(statement)
    finally:
        connection.close()
