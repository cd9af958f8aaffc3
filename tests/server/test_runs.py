"""Runs in worker processes: result, live progress, bounded queue (429), cancel, time limit, a killed worker."""

from __future__ import annotations

import json
import os
import signal
import time

import jsonschema_rs

from tests.server.console import console, fast_settings, slow_scenario, wait_for


def sse_events(text: str) -> list[dict]:
    return [json.loads(line[len("data: ") :]) for line in text.splitlines() if line.startswith("data: ")]


def test_a_run_solves_in_a_worker_and_streams_progress(app_console):
    client, admin = app_console.client, app_console.admin
    started = app_console.start_run(app_console.scenario_id("resist_convex"))
    assert started.status_code == 202 and started.json()["state"] == "queued"
    run_id = started.json()["id"]
    events = sse_events(client.get(f"/api/v1/runs/{run_id}/events", headers=admin).text)
    assert events[-1]["state"] == "solved"
    assert [e["state"] for e in events] == sorted((e["state"] for e in events), key=["queued", "solving", "solved"].index)
    result = client.get(f"/api/v1/runs/{run_id}/result", headers=admin).json()
    assert result["schema"] == 2 and result["status"] == "resisted" and set(result["trajectories"]) == {"F1", "F2", "A"}
    assert "store" in result and all("displacements" not in frame for frame in result["frames"])  # the fields: GET .../frames/{k}
    published = client.get("/api/v1/openapi.json").json()
    answer = published["paths"]["/api/v1/runs/{run_id}/result"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert answer["$ref"] == "#/components/schemas/ResultDocument"
    schema = jsonschema_rs.validator_for({"$ref": answer["$ref"], "components": published["components"]})
    assert schema.is_valid(result) and not schema.is_valid({**result, "analysis": "pickup"})
    assert client.get(f"/api/v1/runs/{run_id}/scenario", headers=admin).json()["name"] == "resist_convex"
    assert client.get("/api/v1/runs", headers=admin).json()["data"][0]["id"] == run_id
    assert [a["action"] for a in app_console.audit() if a["target_type"] == "run" and a["target_id"] == run_id] == [
        "run.solved",
        "run.start",
    ]


def test_invalid_run_and_unsolved_result(app_console):
    client, admin = app_console.client, app_console.admin
    assert app_console.start_run(12345).status_code == 404
    scenario_id = app_console.create_scenario("slow", slow_scenario())
    run_id = app_console.start_run(scenario_id).json()["id"]
    assert client.get(f"/api/v1/runs/{run_id}/result", headers=admin).status_code == 409
    assert client.post(f"/api/v1/runs/{run_id}/cancel", headers=admin).status_code == 200
    assert app_console.wait_run(run_id)["state"] == "cancelled"
    assert client.post(f"/api/v1/runs/{run_id}/cancel", headers=admin).status_code == 409


def test_full_queue_gets_429_fast_and_cancel_frees_it(tmp_path):
    with console(fast_settings(tmp_path / "data", solver_workers=1, solver_queue_size=1)) as running:
        scenario_id = running.create_scenario("slow", slow_scenario())
        first = running.start_run(scenario_id).json()["id"]
        wait_for(lambda: running.run(first)["state"] == "solving", what="first run solving")
        second = running.start_run(scenario_id)
        assert second.status_code == 202
        began = time.perf_counter()
        third = running.start_run(scenario_id)
        elapsed_s = time.perf_counter() - began
        assert third.status_code == 429 and "queue full" in third.json()["detail"]
        assert elapsed_s < 0.05, elapsed_s
        assert running.client.post(f"/api/v1/runs/{first}/cancel", headers=running.admin).status_code == 200
        assert running.wait_run(first)["state"] == "cancelled"
        assert running.client.post(f"/api/v1/runs/{second.json()['id']}/cancel", headers=running.admin).status_code == 200
        assert running.start_run(running.scenario_id("resist_convex")).status_code == 202
        assert any(a["outcome"] == "refused" for a in running.audit("run.start"))


def test_over_time_solve_is_killed_and_the_api_stays_responsive(tmp_path):
    with console(fast_settings(tmp_path / "data", solve_time_limit_s=1.0)) as running:
        run_id = running.start_run(running.create_scenario("slow", slow_scenario())).json()["id"]
        wait_for(lambda: running.run(run_id)["state"] == "solving", what="solving")
        began = time.perf_counter()
        assert running.client.get("/api/v1/scenarios", headers=running.admin).status_code == 200
        assert time.perf_counter() - began < 0.5
        run = running.wait_run(run_id, timeout_s=15)
        assert run["state"] == "failed" and "time limit" in run["error"]


def test_killing_the_worker_mid_run_fails_the_run_and_the_next_run_works(app_console):
    run_id = app_console.start_run(app_console.create_scenario("slow", slow_scenario())).json()["id"]
    solver = app_console.client.app.state.services.solver
    pid = wait_for(lambda: solver.worker_pid(run_id), what="worker pid")
    os.kill(pid, signal.SIGKILL)
    run = app_console.wait_run(run_id)
    assert run["state"] == "failed" and "died" in run["error"] and "-9" in run["error"]
    assert app_console.solved_run() > run_id
