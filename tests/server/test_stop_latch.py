"""STOP latches the rig: against a starting execution, what the emulated devices *received*.

The console drives both emulators through the real drivers and links. Each round starts an
execution and sends STOP after a random delay (before the execution exists, while it is being
committed, during the readiness checks or the approach); after the STOP answer neither emulator may receive any
byte but a stop, the next execution is refused naming the stop, and clearing re-allows it.
"""

from __future__ import annotations

import random
import threading
import time
from importlib import resources

import httpx

from app.server.settings import ServerSettings
from hardware.adept.emulator import AdeptEmulator
from hardware.adept.simple_message import CobraPose, MsgType
from hardware.barrett.emulator import BarrettEmulator
from hardware.calibration import load_calibration
from hardware.facts import load_facts
from tests.server.console import Console, fast_settings, live_server, real_rig_file, wait_for

ROUNDS = 25
STOP_SEQ_BYTES = (-4).to_bytes(4, "little", signed=True)


def adept_non_stops_after(adept: AdeptEmulator, after_s: float) -> list[str]:
    """Frames after ``after_s`` that are neither a stop nor a query that cannot move the arm."""
    queries = (MsgType.PING, MsgType.STATUS, load_facts().adept.cart_pose_msg_type)
    return [
        f"{r.connection} msg_type {r.frame.msg_type}"
        for r in adept.received
        if r.time_monotonic_s > after_s
        and not (r.frame.msg_type == MsgType.JOINT_TRAJ_PT and r.frame.body[:4] == STOP_SEQ_BYTES)
        and r.frame.msg_type not in queries
    ]


def barrett_non_stops_after(barrett: BarrettEmulator, after_s: float) -> list[str]:
    """Hand commands after ``after_s`` other than a stop or a query (FGET)."""
    return [text for at, text in barrett.received if at > after_s and text.strip() not in ("2T", "") and "FGET" not in text]


def emulated_settings(tmp_path, adept: AdeptEmulator, barrett: BarrettEmulator) -> ServerSettings:
    """The real backend on the emulators (which run 25x faster): a "real" rig file, real-time host timeouts."""
    return fast_settings(
        tmp_path / "data",
        backend="real",
        rig_file=real_rig_file(tmp_path / "rigs"),
        adept_host="127.0.0.1",
        adept_motion_port=adept.motion_port,
        adept_system_port=adept.system_port,
        barrett_port=barrett.slave_path,
        device_time_scale=1.0,
    )


def test_stop_during_a_starting_execution_lets_no_motion_byte_through(tmp_path):
    facts = load_facts()
    home = load_calibration().home.arm_pose(facts)
    home_counts = load_calibration().home.finger_counts
    rng = random.Random(11)
    with (
        AdeptEmulator(facts.adept, facts.cobra, time_scale=25.0, home=home) as adept,
        BarrettEmulator(facts.barrett, time_scale=25.0, hi_duration_s=0.2) as barrett,
        live_server(emulated_settings(tmp_path, adept, barrett)) as (url, announcements),
        httpx.Client(base_url=url, timeout=20.0) as client,
        httpx.Client(base_url=url, timeout=20.0) as stopper,
    ):
        running = Console(client, announcements)
        trajectory = running.trajectory(running.solved_run(), speed_m_s=0.01)
        running.initialize_hand()  # once per power-up, before the rounds (a STOP aborts it like an execution)
        outcomes = {"refused, latched": 0, "aborted": 0}
        for round_index in range(ROUNDS):
            adept.pose = CobraPose(*home.as_tuple())  # the operator brought the arm home (teach pendant)
            barrett.motors["2"].P = home_counts  # and the finger to its home counts
            approval = running.approve(trajectory).json()
            started: list[httpx.Response] = []
            starter = threading.Thread(
                target=lambda: started.append(
                    running.execute(approval["id"], trajectory["sha256"], f"race-{round_index}", initialize=False)
                )
            )
            starter.start()
            time.sleep(rng.uniform(0.0, 0.12))
            stop = stopper.post("/api/v1/stop")  # no token: STOP is open to anyone who reaches the console
            answered_s = time.monotonic()
            assert stop.status_code == 200, stop.text
            starter.join()
            if started[0].status_code == 409:
                assert "STOP #" in started[0].json()["detail"]
                outcomes["refused, latched"] += 1
            else:
                assert started[0].status_code == 201, started[0].text
                done = running.wait_execution(started[0].json()["id"])
                assert done["state"] == "aborted" and "STOP #" in done["detail"], done
                outcomes["aborted"] += 1
            time.sleep(0.05)  # anything still in flight would arrive now
            assert adept_non_stops_after(adept, answered_s) == [], round_index
            assert barrett_non_stops_after(barrett, answered_s) == [], round_index
            live = approval if started[0].status_code == 409 else running.approve(trajectory).json()
            refused = running.execute(live["id"], trajectory["sha256"], f"latched-{round_index}", initialize=False)
            assert refused.status_code == 409 and f"STOP #{stop.json()['stop_id']}" in refused.json()["detail"]
            cleared = client.post("/api/v1/stop/clear", headers=running.admin, json={"reason": f"round {round_index} checked"})
            assert cleared.status_code == 200 and not cleared.json()["engaged"], cleared.text
            assert client.post(f"/api/v1/approvals/{live['id']}/revoke", headers=running.admin).status_code == 200
        assert outcomes["aborted"] >= 10, outcomes  # the delays reached executions that had been committed
        adept.pose = CobraPose(*home.as_tuple())
        barrett.motors["2"].P = home_counts
        final = running.execute(running.approve(trajectory).json()["id"], trajectory["sha256"], "after-clear")
        assert final.status_code == 201
        assert running.wait_execution(final.json()["id"])["state"] == "succeeded"
        assert stopper.get("/api/v1/stop", headers=running.admin).json()["stop_id"] == ROUNDS


def test_the_latch_survives_a_restart_and_refuses_until_cleared(tmp_path):
    settings = fast_settings(tmp_path / "data")
    with live_server(settings) as (url, announcements), httpx.Client(base_url=url, timeout=20.0) as client:
        running = Console(client, announcements)
        trajectory = running.trajectory(running.solved_run(), speed_m_s=0.01)
        assert client.post("/api/v1/stop").json()["latch_durable"] is True
    with live_server(settings) as (url, _), httpx.Client(base_url=url, timeout=20.0) as client:
        running.client = client
        state = client.get("/api/v1/stop", headers=running.admin).json()
        assert state["engaged"] and state["stop_id"] == 1
        approval = running.approve(trajectory).json()
        refused = running.execute(approval["id"], trajectory["sha256"], "after-restart")
        assert refused.status_code == 409 and "STOP #1" in refused.json()["detail"]
        viewer = running.user("viewer")
        assert client.post("/api/v1/stop/clear", headers=viewer, json={"reason": "not mine"}).status_code == 403
        assert client.post("/api/v1/stop/clear", headers=running.admin, json={"reason": "checked the cell"}).status_code == 200
        assert client.post("/api/v1/stop/clear", headers=running.admin, json={"reason": "again"}).status_code == 409
        started = running.execute(approval["id"], trajectory["sha256"], "cleared")
        assert started.status_code == 201
        done = running.wait_execution(started.json()["id"])
        assert done["state"] == "succeeded", done
        clears = running.audit("stop.clear")
        assert [c["outcome"] for c in clears] == ["refused", "ok"]


def test_a_calibration_change_changes_the_plan_and_nothing_moves(tmp_path):
    """The approval binds the plan: shifting T_base_scene by 50 mm changes its hash; the old approval is refused."""
    rig = tmp_path / "shifted.toml"
    shipped = resources.files("hardware").joinpath("rigs/simulated.toml").read_text(encoding="utf-8")
    rig.write_text(shipped.replace('name = "simulated"', 'name = "bench"'))
    settings = fast_settings(tmp_path / "data", rig_file=rig)
    with live_server(settings) as (url, announcements), httpx.Client(base_url=url, timeout=20.0) as client:
        running = Console(client, announcements)
        trajectory = running.trajectory(running.solved_run(), speed_m_s=0.01)
        plan = running.plan(trajectory)
        segments = trajectory["report"]["segment_count"]
        assert [s["phase"] for s in plan["steps"]] == ["approach"] * 3 + ["segment"] * segments + ["release"] + ["return"] * 2
        approach = plan["steps"][1]["arm"]  # after the finger's move to its start: the translation above the start
        assert approach["from_mm"] == plan["home_mm"] and plan["steps"][2]["arm"]["distance_mm"] == 100.0  # the descent is shown
        approval = running.approve(trajectory).json()
        assert approval["plan_sha256"] == plan["sha256"]
    rig.write_text(rig.read_text().replace("translation_base_scene_m = [0.40, 0.0, 0.10]", "translation_base_scene_m = [0.45, 0.0, 0.10]"))
    with live_server(settings) as (url, _), httpx.Client(base_url=url, timeout=20.0) as client:
        running.client = client
        shifted = running.plan(trajectory)
        assert shifted["sha256"] != plan["sha256"] and shifted["calibration_sha256"] != plan["calibration_sha256"]
        assert shifted["steps"][1]["arm"]["to_mm"][0] == approach["to_mm"][0] + 50.0
        refused = running.execute(approval["id"], trajectory["sha256"], "shifted")
        assert refused.status_code == 409 and "not the approved" in refused.json()["detail"]
        assert client.get("/api/v1/executions", headers=running.admin).json()["count"] == 0
        assert client.post(f"/api/v1/approvals/{approval['id']}/revoke", headers=running.admin).status_code == 200
        stale = running.approve(trajectory, plan_sha256=plan["sha256"])
        assert stale.status_code == 409 and "plan_sha256" in stale.json()["detail"]


def test_progress_is_committed_step_by_step(tmp_path):
    with (
        live_server(fast_settings(tmp_path / "data", device_time_scale=5.0)) as (url, announcements),
        httpx.Client(base_url=url, timeout=20.0) as client,
    ):
        running = Console(client, announcements)
        trajectory = running.trajectory(running.solved_run(), speed_m_s=0.005)
        started = running.execute(running.approve(trajectory).json()["id"], trajectory["sha256"], "progress").json()
        seen = wait_for(
            lambda: (e := running.execution(started["id"]))["segments_completed"] >= 2 and e, 30.0, what="two committed segments"
        )
        assert seen["state"] == "executing" and seen["phase"] == "segment"
        done = running.wait_execution(started["id"])
        segments = trajectory["report"]["segment_count"]
        assert done["state"] == "succeeded" and done["segments_completed"] == segments and done["phase"] == "return"
        assert done["plan_sha256"] == running.plan(trajectory)["sha256"]


def test_stop_and_clear_racing_keep_gate_record_and_file_in_step(tmp_path):
    """Many STOPs (engage, then persist on another thread) racing clears, with random delays."""
    from app.server.stop_latch import StopLatch
    from hardware.gate import MotionGate

    rng = random.Random(5)
    gate = MotionGate()
    latch = StopLatch(tmp_path / "stop-latch.json", gate)

    def stops() -> None:
        for _ in range(150):
            latch.engage("127.0.0.1")
            time.sleep(rng.uniform(0, 0.001))
            latch.persist()

    def clears() -> None:
        for _ in range(150):
            time.sleep(rng.uniform(0, 0.001))
            if latch.record.engaged:
                latch.clear("operator", "checked")

    threads = [threading.Thread(target=stops), threading.Thread(target=clears)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    latch.persist()
    assert latch.record.stop_id == 150
    assert (gate.reason is not None) == latch.record.engaged
    assert StopLatch(tmp_path / "stop-latch.json", MotionGate()).record == latch.record
    latch.engage("127.0.0.1")  # the last word is a stop: it holds whatever clears raced it
    assert gate.reason is not None and "STOP #151" in gate.reason


def test_an_unreadable_latch_file_starts_latched(tmp_path):
    from app.server.stop_latch import StopLatch
    from hardware.gate import MotionGate

    (tmp_path / "stop-latch.json").write_text("{not json")
    gate = MotionGate()
    assert StopLatch(tmp_path / "stop-latch.json", gate).record.engaged and gate.reason is not None


def test_stop_port_stops_an_execution_and_answers_only_stop(tmp_path):
    """STOP's own listener: no token, latches and aborts like POST /api/v1/stop; CORS only for the console."""
    with (
        live_server(fast_settings(tmp_path / "data", device_time_scale=5.0)) as (url, announcements),
        httpx.Client(base_url=url, timeout=20.0) as client,
    ):
        running = Console(client, announcements)
        lane = client.get("/api/v1/stop/lane").json()["url"]
        assert any(lane in line for line in announcements)
        assert f"connect-src 'self' {lane.removesuffix('/stop')}" in client.get("/").headers["content-security-policy"]
        trajectory = running.trajectory(running.solved_run(), speed_m_s=0.005)
        started = running.execute(running.approve(trajectory).json()["id"], trajectory["sha256"], "lane").json()
        wait_for(lambda: running.execution(started["id"])["phase"] is not None, 30.0, what="the approach done")
        stopped = httpx.post(lane, headers={"Origin": url, **running.admin})
        assert stopped.status_code == 200 and stopped.json()["stopped_execution_ids"] == [started["id"]]
        assert stopped.headers["access-control-allow-origin"] == url
        done = running.wait_execution(started["id"], timeout_s=5.0)
        assert done["state"] == "aborted" and f"STOP #{stopped.json()['stop_id']}" in done["detail"]
        assert client.get("/api/v1/stop", headers=running.admin).json()["engaged"]
        preflight = httpx.options(lane, headers={"Origin": url, "Access-Control-Request-Method": "POST"})
        assert preflight.status_code == 204 and preflight.headers["access-control-allow-headers"] == "Authorization"
        assert "access-control-allow-origin" not in httpx.post(lane, headers={"Origin": "http://evil.example"}).headers
        assert httpx.get(lane).status_code == 405 and httpx.post(lane.replace("/stop", "/other")).status_code == 404
        assert httpx.post(lane, content=b"x" * 5000).status_code == 413
        wait_for(lambda: len(running.audit("stop")) == 2, 10.0, what="the audit rows, written after the answers")
        assert [s["actor_name"] for s in running.audit("stop")] == ["anonymous", "admin"]


def test_a_torn_latch_block_fails_closed_and_a_long_reason_fits(tmp_path):
    from app.server.stop_latch import StopLatch
    from hardware.gate import MotionGate

    path = tmp_path / "stop-latch.json"
    latch = StopLatch(path, MotionGate())
    latch.engage("::ffff:203.0.113.7")
    assert latch.persist()
    assert latch.clear("ｏｐｅｒａｔｏｒ" * 8, "😀" * 500) is not None  # the longest reason, 4 bytes per character
    latch.close()
    assert StopLatch(path, MotionGate()).record == latch.record
    block = bytearray(path.read_bytes())
    block[40:44] = b"XXXX"  # a write torn by a crash
    path.write_bytes(bytes(block))
    gate = MotionGate()
    assert StopLatch(path, gate).record.engaged and gate.reason is not None
