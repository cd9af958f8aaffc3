"""A solved run shown in the viewer from the console (the issue's "link into the viewer at that run")."""

from __future__ import annotations

import json

from app.server.models import RunRow
from app.store import load_result
from tests.server.console import console, fast_settings


def test_a_solved_run_replaces_the_viewer_timeline(tmp_path):
    with console(fast_settings(tmp_path / "data", viewer=True)) as running:
        run_id = running.solved_run()
        result = running.client.get(f"/api/v1/runs/{run_id}/result", headers=running.admin).json()
        response = running.client.post(f"/api/v1/runs/{run_id}/view", headers=running.admin)
        assert response.status_code == 200, response.text
        info = running.client.get("/api/v1/info", headers=running.admin).json()
        assert response.json()["viewer_url"] == info["viewer_url"]
        services = running.client.app.state.services
        session = services.viewer.session
        assert session.pool is services.solver.pool, "the viewer's Run is queued and limited like the console's runs"
        assert session.wait_idle()
        assert session.model.status == result["status"]
        assert len(session.model.frames) == len(result["frames"]) and len(session.model.events) == len(result["events"])
        assert session.scenario_label == f"run {run_id}: resist_convex"
        viewer_user = running.user("viewer")
        assert running.client.post(f"/api/v1/runs/{run_id}/view", headers=viewer_user).status_code == 200
        missing = running.client.post("/api/v1/runs/999/view", headers=running.admin)
        assert missing.status_code == 404 and "run" in missing.json()["detail"]


def test_showing_needs_a_viewer_and_a_result(app_console):
    run_id = app_console.solved_run()
    refused = app_console.client.post(f"/api/v1/runs/{run_id}/view", headers=app_console.admin)
    assert refused.status_code == 409 and "not running" in refused.json()["detail"]
    assert app_console.client.post(f"/api/v1/runs/{run_id}/view").status_code == 401


def test_a_solved_pickup_run_is_shown_in_3d(tmp_path):
    with console(fast_settings(tmp_path / "data", viewer=True)) as running:
        run_id = running.solved_run("pickup_sphere")
        result = running.client.get(f"/api/v1/runs/{run_id}/result", headers=running.admin).json()
        response = running.client.post(f"/api/v1/runs/{run_id}/view", headers=running.admin)
        assert response.status_code == 200, response.text
        session = running.client.app.state.services.viewer.session
        assert session.wait_idle()
        assert session.scenario.analysis == "pickup" and session.model.status == result["status"]
        assert session.model.table_height_m == result["table"]["height"]
        assert len(session.model.frames) == len(result["frames"]) and len(session.model.events) == len(result["events"])


def test_a_stored_result_that_no_longer_parses_is_refused_naming_the_field(tmp_path):
    """A run solved before results were files keeps its version-1 document in its row: served and read from there."""
    with console(fast_settings(tmp_path / "data", viewer=True)) as running:
        run_id = running.solved_run()
        with running.client.app.state.services.database.write_sessions.begin() as session:
            run = session.get(RunRow, run_id)
            document = load_result(tmp_path / "data" / run.result_path).model_dump(mode="json")
            del document["frames"][3]["fingers"]["F1"]["position"]
            run.result, run.result_path, run.result_sha256 = json.dumps(document), None, None
        shown = running.client.post(f"/api/v1/runs/{run_id}/view", headers=running.admin)
        assert shown.status_code == 409, shown.text
        assert shown.json()["detail"] == f"run {run_id}'s result no longer parses: frames.3.fingers.F1.position: Field required"
        derived = running.client.post(f"/api/v1/runs/{run_id}/trajectories", headers=running.admin, json={})
        assert derived.status_code == 409 and "frames.3.fingers.F1.position: Field required" in derived.json()["detail"], derived.text
        stored = running.client.get(f"/api/v1/runs/{run_id}/result", headers=running.admin)
        assert stored.status_code == 200 and stored.json() == document  # served exactly as stored
