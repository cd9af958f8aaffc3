"""Issue 11, item 7: the bundled 3D pickup runs end to end through the console on the simulated
pickup rig (hardware/rigs/pickup.toml: the hand rides on the Cobra, so the lift is an arm motion)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.server.console import console, fast_settings

PICKUP_RIG = Path(__file__).resolve().parents[2] / "hardware" / "rigs" / "pickup.toml"


def test_the_pickup_run_derives_approves_and_executes_on_the_simulated_pickup_rig(tmp_path):
    with console(fast_settings(tmp_path / "data", rig_file=PICKUP_RIG)) as running:
        response = running.start_run(running.scenario_id("pickup_sphere"))
        assert response.status_code == 202, response.text
        run = running.wait_run(response.json()["id"], timeout_s=120.0)
        assert run["state"] == "solved", run

        trajectory = running.trajectory(run["id"], mode="per_interval", speed_m_s=0.01)
        report = trajectory["report"]
        assert trajectory["valid"], report["violations"]
        assert report["rig"] == "simulated-pickup" and report["segment_count"] == 2  # the squeeze, then the lift
        result = running.client.get(f"/api/v1/runs/{run['id']}/result", headers=running.admin).json()
        for name in ("F1", "F2"):  # each tip: the squeeze depth (s = 1), then the 20 mm lift
            assert report["fingers"][name]["travel_mm"] == pytest.approx(1000 * result["lift_depth"] + 20.0, abs=1e-3)

        approval = running.approve(trajectory)
        assert approval.status_code == 201, approval.text
        started = running.execute(approval.json()["id"], trajectory["sha256"], "pickup-1")
        assert started.status_code in (200, 201, 202), started.text
        execution = running.wait_execution(started.json()["id"], timeout_s=60.0)
        assert execution["state"] == "succeeded", execution
        assert execution["segments_completed"] == 2
