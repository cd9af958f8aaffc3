"""The rig's routes on the simulated backend: its state, the hand's initialisation (HI) as an
operator-confirmed procedure that executions wait for, speed scaling bound into the approval,
the dry run, and the retract after an abort; each checked on what the simulated devices did
(the simulated rig's emulators, which every execution shares, and the frames recorded for them)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from hardware.adept.simple_message import Codec
from hardware.facts import load_facts
from hardware.replay import command_frames, load_log
from tests.server.console import Console, console, fast_settings, wait_for

FACTS = load_facts()


def simulated(running: Console):  # type: ignore[no-untyped-def]
    """The simulated rig (its emulators: arm pose and brake latch, finger counts, hand initialised), shared by every execution."""
    return running.client.app.state.services.rig.simulated


def sent_cart_lines(running: Console, execution_id: int) -> list:  # type: ignore[type-arg]
    """The CART_LINE requests recorded as written to the arm during an execution."""
    settings = running.client.app.state.services.settings
    records = load_log(settings.executions_dir / f"execution-{execution_id}.jsonl")
    codec = Codec.for_facts(FACTS.adept)
    return [
        codec.parse_cart_line_request(f.data[16:])
        for f in command_frames(records, FACTS)
        if f.device == "adept.motion" and f.direction == "tx"
    ]


@pytest.fixture
def trajectory(app_console):
    return app_console.trajectory(app_console.solved_run(), speed_m_s=0.01)


def test_rig_state_and_no_execution_before_the_hand_is_initialised(app_console, trajectory):
    rig = app_console.rig()
    assert (rig["name"], rig["backend"], rig["purpose"]) == ("simulated", "simulated", "simulated")
    assert rig["hand"]["initialized"] is False and rig["hand"]["durable"] is False
    assert rig["stop_engaged"] is False and rig["busy"] is None
    approval = app_console.approve(trajectory).json()
    refused = app_console.execute(approval["id"], trajectory["sha256"], "before-hi", initialize=False)
    assert refused.status_code == 409 and "/api/v1/rig/hand/initialize" in refused.json()["detail"]
    state = simulated(app_console)
    assert state.hand_initialized is False and state.finger_counts == 0.0  # nothing moved
    operator = app_console.user("operator")
    planner = app_console.user("planner")
    assert app_console.client.post("/api/v1/rig/hand/initialize", headers=planner, json={"confirm_fingers_move": True}).status_code == 403
    for body in ({}, {"confirm_fingers_move": False}, {"confirm_fingers_move": 1}):
        unconfirmed = app_console.client.post("/api/v1/rig/hand/initialize", headers=operator, json=body)
        assert unconfirmed.status_code == 422 and "confirm_fingers_move" in unconfirmed.json()["detail"]
    done = app_console.initialize_hand(operator)
    assert done["kind"] == "hand.initialize" and "300 counts" in done["detail"]
    assert state.hand_initialized is True and round(state.finger_counts) == 300  # HI, then to the home counts
    hand = app_console.rig()["hand"]
    assert hand["initialized"] and hand["initialized_by"].startswith("operator-")
    started = app_console.execute(approval["id"], trajectory["sha256"], "after-hi", initialize=False)
    assert started.status_code == 201, started.text
    assert app_console.wait_execution(started.json()["id"])["state"] == "succeeded"
    actions = [(a["action"], a["outcome"]) for a in app_console.audit() if a["action"].startswith("rig.hand")]
    assert ("rig.hand.initialize", "ok") in actions and ("rig.hand.initialize.succeeded", "ok") in actions


@pytest.fixture
def slow_console(tmp_path):
    """Devices 4x faster than real: slow enough to stop an execution or a procedure on its way."""
    with console(fast_settings(tmp_path / "data", device_time_scale=4.0)) as running:
        yield running


def stop_on_the_way(running: Console, slow_speed_m_s: float = 0.005, min_travel_mm: float = 0.0) -> dict:
    """Initialise the hand, start an execution and STOP it once its first step is done (arm on its way) and the
    emulated arm has travelled at least `min_travel_mm` from where it started."""
    running.initialize_hand()
    arm = simulated(running).arm
    home = np.array([arm.pose.x_mm, arm.pose.y_mm, arm.pose.z_mm])
    slow = running.trajectory(running.solved_run(), speed_m_s=slow_speed_m_s)
    started = running.execute(running.approve(slow).json()["id"], slow["sha256"], "to-abort").json()
    wait_for(lambda: running.execution(started["id"])["phase"] is not None, 30.0, interval_s=0.005, what="the first step done")
    wait_for(
        lambda: np.linalg.norm(np.array([arm.pose.x_mm, arm.pose.y_mm, arm.pose.z_mm]) - home) >= min_travel_mm,
        30.0,
        interval_s=0.005,
        what=f"the arm {min_travel_mm} mm on its way",
    )
    assert running.client.post("/api/v1/stop").json()["stopped_execution_ids"] == [started["id"]]
    done = running.wait_execution(started["id"])
    assert done["state"] == "aborted", done
    return done


def test_hand_initialise_is_refused_while_latched_or_busy(slow_console):
    app_console = slow_console
    assert app_console.client.post("/api/v1/stop").status_code == 200
    latched = app_console.client.post("/api/v1/rig/hand/initialize", headers=app_console.admin, json={"confirm_fingers_move": True})
    assert latched.status_code == 409 and "STOP #1" in latched.json()["detail"]
    assert simulated(app_console).hand_initialized is False
    app_console.client.post("/api/v1/stop/clear", headers=app_console.admin, json={"reason": "checked"})
    app_console.initialize_hand()
    slow = app_console.trajectory(app_console.solved_run(), speed_m_s=0.005)
    started = app_console.execute(app_console.approve(slow).json()["id"], slow["sha256"], "busy").json()
    busy = app_console.client.post("/api/v1/rig/hand/initialize", headers=app_console.admin, json={"confirm_fingers_move": True})
    assert busy.status_code == 409 and f"execution {started['id']}" in busy.json()["detail"]
    assert app_console.rig()["busy"] is not None
    app_console.client.post("/api/v1/stop")
    assert app_console.wait_execution(started["id"])["state"] == "aborted"


def test_speed_scale_is_bound_into_the_approval_and_scales_what_is_sent(app_console):
    # 0.05 m/s: slower trajectories at 10 % would ask the finger for less than its minimum velocity.
    trajectory = app_console.trajectory(app_console.solved_run(), speed_m_s=0.05)
    full = app_console.plan(trajectory)
    tenth = app_console.plan(trajectory, speed_scale=0.1)
    assert full["speed_scale"] == 1.0 and tenth["speed_scale"] == 0.1 and tenth["sha256"] != full["sha256"]
    for bad in (0, 5e-324, 0.009, -0.1, 1.01, "x"):
        response = app_console.client.get(
            f"/api/v1/trajectories/{trajectory['id']}/plan", headers=app_console.admin, params={"speed_scale": bad}
        )
        assert response.status_code == 422 and "speed_scale" in response.json()["detail"]
    mixed = app_console.approve(trajectory, plan_sha256=full["sha256"], speed_scale=0.1)
    assert mixed.status_code == 409 and "speed scale 0.1" in mixed.json()["detail"]
    approval = app_console.approve(trajectory, speed_scale=0.1)
    assert approval.status_code == 201 and approval.json()["speed_scale"] == 0.1
    assert approval.json()["plan_sha256"] == tenth["sha256"]
    started = app_console.execute(approval.json()["id"], trajectory["sha256"], "tenth")
    assert started.status_code == 201 and started.json()["speed_scale"] == 0.1 and started.json()["plan_sha256"] == tenth["sha256"]
    assert app_console.wait_execution(started.json()["id"], timeout_s=60.0)["state"] == "succeeded"
    sent = [round(line.speed_mm_s, 3) for line in sent_cart_lines(app_console, started.json()["id"])]
    planned_full = [step["arm"]["speed_mm_s"] for step in full["steps"] if step["arm"]]
    assert len(sent) == len(planned_full) and sent == pytest.approx([0.1 * s for s in planned_full], rel=1e-3)


def test_dry_run_reads_the_rig_and_lists_the_frames_without_moving_it(app_console, trajectory):
    app_console.initialize_hand()
    state = simulated(app_console)
    before = (state.arm.pose, state.finger_counts)
    response = app_console.client.get(
        f"/api/v1/trajectories/{trajectory['id']}/dry-run", headers=app_console.admin, params={"speed_scale": 0.5}
    )
    assert response.status_code == 200, response.text
    dry = response.json()
    assert dry["plan_sha256"] == app_console.plan(trajectory, speed_scale=0.5)["sha256"] and dry["failure"] is None
    reading = dry["reading"]
    assert reading["status"]["drives_powered"] == 1 and reading["finger_counts"] == 300 and reading["pose_mm"] == [400.0, 0.0, 300.0]
    lines = [f for f in dry["frames"] if f["meaning"].startswith("CART_LINE seq")]
    plan = app_console.plan(trajectory, speed_scale=0.5)
    assert len(lines) == sum(1 for s in plan["steps"] if s["arm"])
    assert any(f["device"] == "barrett" and "HSG" in f["meaning"] for f in dry["frames"])
    assert (state.arm.pose, state.finger_counts) == before  # the simulated rig did not move
    assert app_console.client.get(f"/api/v1/trajectories/{trajectory['id']}/dry-run", headers=app_console.user("viewer")).status_code == 403
    too_fast = app_console.client.get(
        f"/api/v1/trajectories/{trajectory['id']}/dry-run", headers=app_console.admin, params={"speed_scale": 2}
    )
    assert too_fast.status_code == 422 and "speed_scale" in too_fast.json()["detail"]


def test_retract_after_an_abort_brings_the_arm_and_the_finger_home(slow_console):
    app_console = slow_console
    state = simulated(app_console)
    stop_on_the_way(app_console)
    home = (400.0, 0.0, 300.0)
    assert (
        tuple(round(v, 1) for v in (state.arm.pose.x_mm, state.arm.pose.y_mm, state.arm.pose.z_mm)) != home
        or round(state.finger_counts) != 300
    )
    latched = app_console.client.get("/api/v1/rig/retract", headers=app_console.admin)  # reading is allowed while stopped
    assert latched.status_code == 200, latched.text
    refused_latched = app_console.client.post(
        "/api/v1/rig/retract", headers=app_console.admin, json={"plan_sha256": latched.json()["sha256"], "confirm": True}
    )
    assert refused_latched.status_code == 409 and "STOP #1" in refused_latched.json()["detail"]
    app_console.client.post("/api/v1/stop/clear", headers=app_console.admin, json={"reason": "checked the cell"})
    review = app_console.client.get("/api/v1/rig/retract", headers=app_console.admin)
    assert review.status_code == 200, review.text
    retract = review.json()
    assert retract["reading"]["finger_counts"] == round(state.finger_counts) and retract["home_mm"] == list(home)
    assert [s["phase"] for s in retract["steps"]][-1] == "return" and retract["steps"][0]["phase"] == "release"
    wrong = app_console.client.post("/api/v1/rig/retract", headers=app_console.admin, json={"plan_sha256": "0" * 64, "confirm": True})
    assert wrong.status_code == 409 and "plan_sha256" in wrong.json()["detail"]
    other_scale = app_console.client.post(
        "/api/v1/rig/retract", headers=app_console.admin, json={"plan_sha256": retract["sha256"], "speed_scale": 0.5, "confirm": True}
    )
    assert other_scale.status_code == 409
    assert (
        app_console.client.post("/api/v1/rig/retract", headers=app_console.admin, json={"plan_sha256": retract["sha256"]}).status_code
        == 422
    )
    ran = app_console.client.post(
        "/api/v1/rig/retract", headers=app_console.admin, json={"plan_sha256": retract["sha256"], "confirm": True}
    )
    assert ran.status_code == 202, ran.text
    done = app_console.wait_procedure(ran.json()["id"])
    assert done["state"] == "succeeded" and done["plan_sha256"] == retract["sha256"], done
    assert tuple(round(v, 3) for v in (state.arm.pose.x_mm, state.arm.pose.y_mm, state.arm.pose.z_mm)) == home
    assert round(state.finger_counts) == 300
    nothing = app_console.client.get("/api/v1/rig/retract", headers=app_console.admin).json()
    assert nothing["steps"] == []
    refused = app_console.client.post(
        "/api/v1/rig/retract", headers=app_console.admin, json={"plan_sha256": nothing["sha256"], "confirm": True}
    )
    assert refused.status_code == 409 and "nothing to retract" in refused.json()["detail"]
    trajectory = app_console.trajectory(app_console.solved_run(), speed_m_s=0.05)
    again = app_console.execute(app_console.approve(trajectory).json()["id"], trajectory["sha256"], "after-retract")
    assert again.status_code == 201 and app_console.wait_execution(again.json()["id"])["state"] == "succeeded"


def test_stop_during_a_retract_aborts_it(slow_console):
    running = slow_console
    state = simulated(running)
    stop_on_the_way(running, min_travel_mm=3.0)  # a retract of 3 mm or more: at 4 mm/s the STOP lands on its way
    running.client.post("/api/v1/stop/clear", headers=running.admin, json={"reason": "checked"})
    retract = running.client.get("/api/v1/rig/retract", headers=running.admin, params={"speed_scale": 0.2}).json()
    arm_legs = [s for s in retract["steps"] if s["phase"] == "return"]
    began_s = time.monotonic()
    ran = running.client.post(
        "/api/v1/rig/retract", headers=running.admin, json={"plan_sha256": retract["sha256"], "speed_scale": 0.2, "confirm": True}
    ).json()
    wait_for(
        lambda: running.client.app.state.services.board.read("procedure", ran["id"])[1].get("phase") != "connecting",
        20.0,
        what="the retract's first step",
    )
    stopped = running.client.post("/api/v1/stop").json()
    assert stopped["stopped_execution_ids"] == []
    done = running.wait_procedure(ran["id"], timeout_s=10.0)
    assert done["state"] == "aborted" and f"STOP #{stopped['stop_id']}" in done["detail"]
    assert state.arm.brake_latched and state.arm.stops_received(), "the arm's controller got STOP_TRAJECTORY and latched"
    # It stopped on the way: the arm either never got the retract's last leg or did not finish it (under
    # load the first STOP may land before the arm left home, so the pose alone does not tell).
    pose = (state.arm.pose.x_mm, state.arm.pose.y_mm, state.arm.pose.z_mm)
    legs_received = state.arm.moves_received(after_s=began_s)
    assert len(legs_received) < len(arm_legs) or tuple(round(v, 1) for v in pose) != (400.0, 0.0, 300.0), (legs_received, pose)
    assert running.rig()["busy"] is None
    assert ("rig.retract.aborted", "failed") in [(a["action"], a["outcome"]) for a in running.audit()]
