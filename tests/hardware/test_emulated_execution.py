"""Full trajectories and injected faults against both emulators, through the real drivers."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from dataclasses import replace

import pytest

from conftest import TIME_SCALE, small_result
from hardware.adept.emulator import AdeptFault
from hardware.backends import real_devices
from hardware.barrett.emulator import BarrettFault
from hardware.errors import EmergencyStop, ExecutionAborted, LinkError, ProtocolError
from hardware.facts import load_facts
from hardware.executor import Executor, ExecutorSettings
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory



@pytest.fixture
def facts():
    """The shipped facts with short driver timeouts, so stalls end fast."""
    shipped = load_facts()
    return replace(
        shipped,
        barrett=replace(shipped.barrett, read_timeout_s=0.5, stop_reply_timeout_s=0.3),
        adept=replace(shipped.adept, reply_timeout_s=0.3),
    )


SETTINGS = ExecutorSettings(time_scale=TIME_SCALE, reply_margin_s=0.5, stop_join_timeout_s=3.0)


@contextmanager
def devices(calibration, facts, adept_emulator, barrett_emulator, recorder):
    with real_devices(
        calibration, facts, recorder, adept_host="127.0.0.1", barrett_port=barrett_emulator.slave_path,
        motion_port=adept_emulator.motion_port, system_port=adept_emulator.system_port,
    ) as (arm, hand):
        hand.initialize()
        yield arm, hand


def motion_commands_after_abort(recorder: Recorder) -> list[bytes]:
    records = recorder.records()
    abort_at = next(i for i, r in enumerate(records) if r.direction == "event" and r.data.startswith(b"abort"))
    later = records[abort_at:]
    return [
        r.data for r in later
        if r.direction == "tx" and ((r.device == "barrett" and b"M " in r.data) or r.device == "adept.motion")
    ]


def stops_sent(recorder: Recorder) -> tuple[bool, bool]:
    tx = recorder.records(direction="tx")
    arm = any(r.device == "adept.system" and r.data[4:8] == b"\x0b\x00\x00\x00" and r.data[16:20] == b"\xfc\xff\xff\xff" for r in tx)
    hand = any(r.device == "barrett" and r.data == b"2T\r" for r in tx)
    return arm, hand


def test_full_trajectory_ends_where_planned(calibration, facts, adept_emulator, barrett_emulator):
    recorder = Recorder()
    progress = []
    traj = Trajectory.from_result(small_result(), speed_m_s=0.01)
    with devices(calibration, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        report = Executor(arm, hand, calibration, facts, recorder, SETTINGS, on_progress=progress.append).run(traj)
    assert [(p.phase, p.segment_index, p.segments_completed) for p in progress] == [
        ("approach", None, 0), ("segment", 0, 1), ("segment", 1, 2), ("release", None, 2), ("return", None, 2)]
    squeezed = progress[2]
    assert squeezed.flange_pose.x_mm == pytest.approx(404.0, abs=0.01) and squeezed.flange_pose.z_mm == pytest.approx(200.0, abs=0.01)
    assert abs(squeezed.finger_counts - 10950) <= calibration.limits.position_tolerance_counts
    assert report.segments_completed == 2 and report.final_pose.z_mm == pytest.approx(300.0, abs=0.01)
    assert (adept_emulator.pose.x_mm, adept_emulator.pose.z_mm) == pytest.approx((400.0, 300.0), abs=0.01)
    assert barrett_emulator.motors["2"].P == calibration.home.finger_counts
    assert all(r.time_unix_s > 0 for r in recorder.records())
    assert {r.device for r in recorder.records()} >= {"adept.motion", "adept.system", "barrett", "executor"}


@pytest.mark.parametrize(
    ("device", "fault", "cause"),
    [
        ("adept", AdeptFault.DROP, LinkError),
        ("adept", AdeptFault.STALL, LinkError),
        ("adept", AdeptFault.GARBAGE, ProtocolError),
        ("adept", AdeptFault.ERROR, Exception),
        ("adept", AdeptFault.ESTOP, EmergencyStop),
        ("barrett", BarrettFault.DROP, LinkError),
        ("barrett", BarrettFault.STALL, LinkError),
        ("barrett", BarrettFault.GARBAGE, ProtocolError),
        ("barrett", BarrettFault.ERROR, Exception),
    ],
)
def test_injected_fault_aborts_and_stops_both(calibration, facts, adept_emulator, barrett_emulator, device, fault, cause):
    recorder = Recorder()
    traj = Trajectory.from_result(small_result(), speed_m_s=0.01)
    with devices(calibration, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        if device == "adept":
            adept_emulator.inject(fault, after_moves=1)
        else:
            barrett_emulator.inject(fault, after_commands=8)
        with pytest.raises(ExecutionAborted) as info:
            Executor(arm, hand, calibration, facts, recorder, SETTINGS).run(traj)
    assert isinstance(info.value.cause, cause), info.value
    # A write is recorded once it is written: over a dropped serial link the hand's stop cannot be.
    assert stops_sent(recorder) == (True, fault is not BarrettFault.DROP)
    assert motion_commands_after_abort(recorder) == []


def test_operator_abort_stops_a_move_in_flight(calibration, facts, adept_emulator, barrett_emulator):
    recorder = Recorder()
    result = small_result()
    result["trajectories"]["F1"][2] = [0.030, 0.0]
    traj = Trajectory.from_result(result, speed_m_s=0.01)
    slow = ExecutorSettings(time_scale=1.0, reply_margin_s=1.0)
    with devices(calibration, facts, adept_emulator, barrett_emulator, recorder) as (arm, hand):
        executor = Executor(arm, hand, calibration, facts, recorder, slow)
        aborted_at: list[float] = []

        def abort_when_moving() -> None:
            deadline = time.monotonic() + 5.0
            while adept_emulator.pose.z_mm > 200.01 and time.monotonic() < deadline:
                time.sleep(0.005)
            adept_emulator.time_scale = 1.0  # the approach ran fast; the long segment runs in real time
            while adept_emulator.pose.x_mm < 402.5 and time.monotonic() < deadline:
                time.sleep(0.005)
            aborted_at.append(time.monotonic())
            executor.abort()

        aborter = threading.Thread(target=abort_when_moving)
        aborter.start()
        with pytest.raises(ExecutionAborted, match="stop"):
            executor.run(traj)
        stopped = time.monotonic()
        aborter.join()
    assert stopped - aborted_at[0] < 0.5
    assert 402.5 <= adept_emulator.pose.x_mm < 410.0
    assert stops_sent(recorder) == (True, True)


def test_watchdog_brakes_when_heartbeat_stops(facts, adept_emulator):
    from hardware.adept.driver import AdeptCobra
    from hardware.adept.simple_message import CobraPose
    from hardware.transport import TcpTransport

    motion = TcpTransport("127.0.0.1", adept_emulator.motion_port, connect_timeout_s=1.0)
    system = TcpTransport("127.0.0.1", adept_emulator.system_port, connect_timeout_s=1.0)
    adept_emulator.time_scale = 1.0
    arm = AdeptCobra(motion, system, facts.adept, heartbeat=False)
    try:
        arm.ping()
        with pytest.raises(Exception, match="stopped"):
            arm.move_line(CobraPose(400.0, 60.0, 200.0, 0.0, 180.0, 0.0), 50.0, 50.0, timeout_s=3.0)
        assert adept_emulator.watchdog_brakes == 1
        assert adept_emulator.pose.y_mm < 60.0
    finally:
        motion.close()
        system.close()
