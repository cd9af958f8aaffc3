"""Supervised motion end to end: AdeptCobra over TCP against the emulator in real time.

Every test asserts on what the emulated controller received and did (its frames, its pose, its
brake latch), not on what the driver believes it sent.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace

import pytest

from hardware.adept.driver import AdeptCobra
from hardware.adept.emulator import MODE_MANUAL, AdeptEmulator, AdeptFault
from hardware.adept.simple_message import CobraPose
from hardware.errors import (
    AdeptFailure,
    GoalMissed,
    HeartbeatLost,
    LinkTimeout,
    MotionStopped,
    NotReady,
    PathDeviation,
)
from hardware.facts import AdeptFacts
from hardware.transport import TcpTransport, Transport

HOME = CobraPose(400.0, 0.0, 300.0, 0.0, 180.0, 0.0)
SPEED_MM_S = 50.0
ACCEL_PCT = 50.0


def along_y(y_mm: float) -> CobraPose:
    return replace(HOME, y_mm=y_mm)


@pytest.fixture
def adept(facts) -> AdeptFacts:
    """Shipped facts with a short reply timeout, so a stalled SYSTEM is noticed within 0.3 s."""
    return replace(facts.adept, reply_timeout_s=0.3)


@pytest.fixture
def emulator(facts, adept) -> Iterator[AdeptEmulator]:
    with AdeptEmulator(adept, facts.cobra, time_scale=1.0, home=HOME) as emulated:
        yield emulated


def connect(emulator: AdeptEmulator, adept: AdeptFacts, *, heartbeat: bool = True) -> AdeptCobra:
    def system() -> Transport:
        return TcpTransport("127.0.0.1", emulator.system_port, connect_timeout_s=1.0, device="adept.system")

    motion = TcpTransport("127.0.0.1", emulator.motion_port, connect_timeout_s=1.0, device="adept.motion")
    driver = AdeptCobra(motion, system(), adept, heartbeat=heartbeat, reconnect_system=system)
    driver.ping()
    return driver


def wait_until(condition: Callable[[], bool], timeout_s: float = 3.0) -> float:
    """Seconds until ``condition`` held; fails the test after ``timeout_s``."""
    began = time.monotonic()
    while not condition():
        assert time.monotonic() - began < timeout_s, "condition not reached in time"
        time.sleep(0.005)
    return time.monotonic() - began


def timeout_for(distance_mm: float) -> float:
    return distance_mm / SPEED_MM_S + 1.0


def test_a_supervised_move_reaches_its_goal_and_status_shows_it_moving(emulator, adept):
    with connect(emulator, adept) as arm:
        arm.require_ready()
        moving: list[int] = []
        watcher = threading.Thread(target=lambda: (wait_until(lambda: emulator.in_motion), moving.append(arm.status().in_motion)))
        watcher.start()
        reached = arm.move_line(along_y(15.0), SPEED_MM_S, ACCEL_PCT, timeout_for(15.0), tolerance_mm=0.5)
        watcher.join()
        assert moving == [1] and arm.status().in_motion == 0
    assert reached.y_mm == pytest.approx(15.0, abs=1e-3) and emulator.pose.y_mm == pytest.approx(15.0, abs=1e-6)
    assert [m.pose.y_mm for m in emulator.moves_received()] == [15.0]
    # The path polls are CART_POSE requests on SYSTEM while the line ran.
    assert len(emulator.frames_received("system", adept.cart_pose_msg_type)) >= 4


def test_heartbeat_loss_before_a_move_sends_no_cart_line(emulator, adept):
    with connect(emulator, adept) as arm:
        emulator.inject(AdeptFault.SYSTEM_STALL, at_once=True, duration_s=1.0)
        time.sleep(0.6)
        with pytest.raises(HeartbeatLost):
            arm.move_line(along_y(15.0), SPEED_MM_S, ACCEL_PCT, timeout_for(15.0))
        assert emulator.moves_received() == [] and emulator.pose == HOME
        assert emulator.brake_latched and emulator.watchdog_brakes == 1


def test_stale_system_reply_refuses_the_move_without_heartbeat(emulator, adept):
    with connect(emulator, adept, heartbeat=False) as arm:
        time.sleep(adept.watchdog_timeout_s - adept.heartbeat_period_s + 0.05)
        with pytest.raises(HeartbeatLost, match="last SYSTEM reply"):
            arm.move_line(along_y(15.0), SPEED_MM_S, ACCEL_PCT, timeout_for(15.0))
        assert emulator.moves_received() == []


def test_heartbeat_loss_during_a_move_brakes_and_stays_braked_until_reset(emulator, adept):
    target = along_y(40.0)
    with connect(emulator, adept) as arm:
        emulator.inject(AdeptFault.SYSTEM_STALL, duration_s=0.8)
        began = time.monotonic()
        with pytest.raises(HeartbeatLost, match="during CART_LINE"):
            arm.move_line(target, SPEED_MM_S, ACCEL_PCT, timeout_for(40.0))
        assert time.monotonic() - began < 0.8  # before the 40 mm line (0.9 s) would have ended
        wait_until(lambda: not emulator.in_motion and not emulator.system_stalled)
    braked_at = emulator.pose
    assert 5.0 < braked_at.y_mm < 35.0 and emulator.brake_latched and emulator.watchdog_brakes >= 1

    with connect(emulator, adept) as fresh:  # new MOTION and SYSTEM clients: the latch stays
        with pytest.raises(AdeptFailure, match="BRAKE_RESET first") as refused:
            fresh.move_line(HOME, SPEED_MM_S, ACCEL_PCT, timeout_for(40.0))
        assert refused.value.result == 5 and emulator.pose == braked_at
        fresh.reset_brake()
        assert not emulator.brake_latched
        fresh.move_line(HOME, SPEED_MM_S, ACCEL_PCT, timeout_for(40.0))
    assert [m.pose.y_mm for m in emulator.moves_received()] == [40.0, 0.0, 0.0]
    assert emulator.pose.y_mm == pytest.approx(0.0, abs=1e-6)


def test_system_only_loss_reconnects_and_refuses_moves_until_reset(emulator, adept):
    with connect(emulator, adept) as arm:
        emulator.inject(AdeptFault.SYSTEM_DROP, at_once=True)
        took_s = wait_until(lambda: emulator.system_clients_accepted == 2)
        assert took_s < adept.reconnect_period_s + 0.5
        assert emulator.brake_latched and emulator.motion_clients_accepted == 1
        wait_until(lambda: len(emulator.frames_received("system", 1)) > 0 and emulator.frames_received("system")[-1].client == 2)
        with pytest.raises(HeartbeatLost, match="reset_brake"):
            arm.move_line(along_y(10.0), SPEED_MM_S, ACCEL_PCT, timeout_for(10.0))
        assert emulator.moves_received() == []
        arm.reset_brake()
        arm.move_line(along_y(10.0), SPEED_MM_S, ACCEL_PCT, timeout_for(10.0))
    assert emulator.pose.y_mm == pytest.approx(10.0, abs=1e-6)


def test_system_drop_mid_move_brakes_the_arm(emulator, adept):
    with connect(emulator, adept) as arm:
        emulator.inject(AdeptFault.SYSTEM_DROP)
        # Whichever comes first: the driver noticing the loss, or the braked move's reply.
        with pytest.raises((HeartbeatLost, MotionStopped)):
            arm.move_line(along_y(30.0), SPEED_MM_S, ACCEL_PCT, timeout_for(30.0))
        wait_until(lambda: arm.heartbeat_error is not None)
        with pytest.raises(HeartbeatLost):
            arm.move_line(HOME, SPEED_MM_S, ACCEL_PCT, timeout_for(30.0))
        assert len(emulator.moves_received()) == 1
    assert 10.0 < emulator.pose.y_mm < 25.0 and emulator.brake_latched
    assert emulator.brake_latches[0][1] == "SYSTEM client lost"


@pytest.mark.parametrize(
    ("attribute", "value", "reason"),
    [
        ("drives_powered", False, "drives not powered"),
        ("e_stopped", True, "e-stop engaged"),
        ("mode", MODE_MANUAL, "mode MANUAL, not AUTO"),
        ("error_code", -1021, "controller error code -1021"),
    ],
)
def test_status_that_forbids_motion_is_not_ready_and_keeps_the_brake(emulator, adept, attribute, value, reason):
    with connect(emulator, adept) as arm:
        arm.require_ready()
        arm.stop()
        setattr(emulator, attribute, value)
        with pytest.raises(NotReady) as info:
            arm.require_ready(brake_latched_ok=True)
        assert info.value.reasons == (reason,)
        with pytest.raises(AdeptFailure, match="BRAKE_RESET"):
            arm.reset_brake()
        assert emulator.brake_latched
    assert emulator.moves_received() == [] and emulator.pose == HOME


def test_latched_brake_alone_is_named(emulator, adept):
    with connect(emulator, adept) as arm:
        arm.stop()
        with pytest.raises(NotReady, match=r"brake latched \(BRAKE_RESET needed\)"):
            arm.require_ready()
        arm.reset_brake()
        assert arm.require_ready().motion_possible == 1


def test_path_deviation_stops_the_arm_off_its_line(emulator, adept):
    target = along_y(20.0)
    with connect(emulator, adept) as arm:
        emulator.inject(AdeptFault.DEVIATE, mm=5.0)
        began = time.monotonic()
        with pytest.raises(PathDeviation, match="left its line"):
            arm.move_line(target, SPEED_MM_S, ACCEL_PCT, timeout_for(20.0), tolerance_mm=1.0)
    stops = emulator.stops_received(after_s=began)
    assert len(stops) >= 1 and stops[0].time_monotonic_s > emulator.frames_received("motion", adept.cart_line_msg_type)[-1].time_monotonic_s
    off_line = abs(emulator.pose.x_mm - HOME.x_mm)
    assert 1.0 < off_line < 5.0 and emulator.pose.y_mm < 20.0 - 1.0
    assert emulator.brake_latches[0][1] == "STOP_TRAJECTORY"


def test_a_move_ending_short_misses_its_goal(emulator, adept):
    with connect(emulator, adept) as arm:
        emulator.inject(AdeptFault.SHORT, mm=2.0)
        with pytest.raises(GoalMissed, match="2.00 mm from its goal"):
            arm.move_line(along_y(12.0), SPEED_MM_S, ACCEL_PCT, timeout_for(12.0), tolerance_mm=0.5)
    assert emulator.pose.y_mm == pytest.approx(10.0, abs=1e-4)
    assert math.isclose(emulator.pose.x_mm, HOME.x_mm)


def test_watchdog_re_arms_with_the_next_system_message(emulator, adept):
    with connect(emulator, adept, heartbeat=False) as arm:
        wait_until(lambda: emulator.watchdog_brakes == 1, timeout_s=1.0)
        arm.ping()
        wait_until(lambda: emulator.watchdog_brakes == 2, timeout_s=1.0)
        arm.reset_brake()
        assert not emulator.brake_latched


def test_pose_polls_keep_the_watchdog_fed_without_heartbeat(emulator, adept):
    with connect(emulator, adept, heartbeat=False) as arm:
        arm.move_line(along_y(40.0), SPEED_MM_S, ACCEL_PCT, timeout_for(40.0), tolerance_mm=0.5)  # 0.9 s > watchdog
    assert emulator.watchdog_brakes == 0 and emulator.pose.y_mm == pytest.approx(40.0, abs=1e-6)


def test_stop_over_a_dropped_system_link_reconnects_once(emulator, adept):
    with connect(emulator, adept, heartbeat=False) as arm:
        emulator.inject(AdeptFault.SYSTEM_DROP, at_once=True)
        wait_until(lambda: emulator.brake_latched)
        arm.stop()
        assert [stop.client for stop in emulator.stops_received()] == [2]


def test_emulate_cli_refuses_at_once_for_a_mid_move_fault():
    from hardware.emulate import main

    assert main(["--duration-s", "0.1", "adept", "--motion-port", "0", "--system-port", "0", "--fault", "short", "--fault-at-once"]) == 2


def test_the_late_reply_of_a_timed_out_move_is_read_before_the_next_move(emulator, adept):
    with connect(emulator, adept) as arm:
        with pytest.raises(LinkTimeout, match="not answered"):
            arm.move_line(along_y(15.0), SPEED_MM_S, ACCEL_PCT, timeout_s=0.1)
        wait_until(lambda: not emulator.in_motion)
        reached = arm.move_line(HOME, SPEED_MM_S, ACCEL_PCT, timeout_for(15.0))
    assert reached.y_mm == pytest.approx(0.0, abs=1e-4) and [m.seq for m in emulator.moves_received()] == [0, 1]
