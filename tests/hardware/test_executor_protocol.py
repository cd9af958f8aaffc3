"""The exact byte exchange of an approved one-segment plan (home check, HI, approach, segment,
retract), and of its abort paths."""

from __future__ import annotations

import struct

import pytest

from hardware.adept.driver import AdeptCobra
from hardware.adept.simple_message import CobraPose
from hardware.barrett.driver import BarrettHand
from hardware.errors import AdeptFailure, BarrettHandError, ExecutionAborted
from hardware.executor import Executor
from hardware.expected_protocol import expected_protocol
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory

from test_adept_protocol import STOP_REPLY, STOP_REQUEST, cart_line_reply_bytes, cart_line_request_bytes

POSE_REQUEST = bytes.fromhex("0c000000" "b2040000" "02000000" "00000000")
HOME = CobraPose(400.0, 0.0, 300.0, 0.0, 180.0, 0.0)
START = CobraPose(400.0, 0.0, 200.0, 0.0, 180.0, 0.0)
END = CobraPose(404.0, 0.0, 200.0, 0.0, 180.0, 0.0)
APPROACH_MM_S = 20.0


def pose_reply(pose: CobraPose) -> bytes:
    return struct.pack("<iiii", 36, 1202, 3, 1) + struct.pack("<6f", *pose.as_tuple())


def hand_pair(command: str, output: str = "") -> tuple[bytes, bytes]:
    body = f"\n\r{output}" if output else ""
    return (f"{command}\r".encode(), f"{command}{body}\n\r=> ".encode())


HAND_HOME = [hand_pair("2HI"), hand_pair("2FGET P", "0")]
HAND_SETUP = HAND_HOME + [hand_pair("2FGET OT", "0"), hand_pair("2FGET CT", "17800"), hand_pair("2FSET HSG 180")]


def hand_move(velocity: int, counts: int, reached: int) -> list[tuple[bytes, bytes]]:
    return [hand_pair(f"2FSET MCV {velocity}"), hand_pair(f"2FSET MOV {velocity}"), hand_pair(f"2M {counts}"),
            hand_pair("2FGET P", str(reached))]


APPROACH_HAND = hand_move(16, 9300, 9300)
APPROACH_ARM = (cart_line_request_bytes(0, START, APPROACH_MM_S, 50.0), cart_line_reply_bytes(0, 1, 0, START))


def trajectory(f1_end: list[float], f2_end: list[float]) -> Trajectory:
    result = {
        "schema": 1,
        "dimension": 2,
        "trajectories": {"F1": [[0.0, 0.0], f1_end], "F2": [[0.03, 0.0], f2_end], "A": [[0.015, 0.0]] * 2},
        "frames": [{"parameter": 0.0}, {"parameter": 1.0}],
    }
    return Trajectory.from_result(result, mode="straightened", speed_m_s=0.01)


def run(calibration, facts, motion_script, system_script, hand_script, traj):
    recorder = Recorder()
    with (
        expected_protocol(motion_script, "adept.motion", recorder) as motion,
        expected_protocol(system_script, "adept.system", recorder) as system,
        expected_protocol(hand_script, "barrett", recorder) as serial,
    ):
        arm = AdeptCobra(motion, system, facts.adept, heartbeat=False)
        hand = BarrettHand(serial, facts.barrett, motor="2")
        outcome = None
        try:
            outcome = Executor(arm, hand, calibration, facts, recorder).run(traj)
        except ExecutionAborted as exc:
            outcome = exc
    return outcome, recorder


def test_approved_plan_exchange(calibration, facts):
    """Home check, HI, limits, approach (both devices), the segment, release, return home."""
    motion = [
        APPROACH_ARM,
        (cart_line_request_bytes(1, END, 8.0, 50.0), cart_line_reply_bytes(1, 1, 0, END)),
        (cart_line_request_bytes(2, HOME, APPROACH_MM_S, 50.0), cart_line_reply_bytes(2, 1, 0, HOME)),
    ]
    system = [(POSE_REQUEST, pose_reply(HOME)), (POSE_REQUEST, pose_reply(HOME))]
    hand = HAND_SETUP + APPROACH_HAND + hand_move(17, 10950, 10948) + hand_move(16, 300, 300) + [hand_pair("2FGET P", "300")]
    report, recorder = run(calibration, facts, motion, system, hand, trajectory([0.004, 0.0], [0.025, 0.0]))
    assert report.segments_completed == 1 and report.final_counts == 300
    assert report.final_pose.z_mm == pytest.approx(300.0)
    assert all(r.data != b"2T\r" for r in recorder.records(direction="tx"))


def test_arm_not_at_home_moves_nothing(calibration, facts):
    system = [(POSE_REQUEST, pose_reply(START)), (STOP_REQUEST, STOP_REPLY)]
    outcome, recorder = run(calibration, facts, [], system, [hand_pair("2T")], trajectory([0.004, 0.0], [0.025, 0.0]))
    assert isinstance(outcome, ExecutionAborted) and "100.0 mm from the plan's home" in str(outcome.cause)
    assert [r.data for r in recorder.records(direction="tx") if r.device == "barrett"] == [b"2T\r"]


def test_arm_failure_stops_both_and_sends_nothing_more(calibration, facts):
    motion = [APPROACH_ARM, (cart_line_request_bytes(1, END, 10.0, 50.0), cart_line_reply_bytes(1, 2, 1, START))]
    system = [(POSE_REQUEST, pose_reply(HOME)), (STOP_REQUEST, STOP_REPLY)]
    hand = HAND_SETUP + APPROACH_HAND + [hand_pair("2T")]
    outcome, _ = run(calibration, facts, motion, system, hand, trajectory([0.004, 0.0], [0.03, 0.0]))
    assert isinstance(outcome, ExecutionAborted) and outcome.segment_index == 0
    assert isinstance(outcome.cause, AdeptFailure) and outcome.cause.result == 1


def test_hand_error_stops_both_and_sends_nothing_more(calibration, facts):
    motion = [APPROACH_ARM]
    system = [(POSE_REQUEST, pose_reply(HOME)), (STOP_REQUEST, STOP_REPLY)]
    hand = HAND_SETUP + APPROACH_HAND + [
        hand_pair("2FSET MCV 17"),
        hand_pair("2FSET MOV 17"),
        (b"2M 10950\r", b"2M 10950\n\rERR 16\n\r=> "),
        hand_pair("2T"),
    ]
    outcome, _ = run(calibration, facts, motion, system, hand, trajectory([0.0, 0.0], [0.025, 0.0]))
    assert isinstance(outcome, ExecutionAborted)
    assert isinstance(outcome.cause, BarrettHandError) and outcome.cause.code == 16


def test_operator_abort_before_start_sends_only_stops(calibration, facts):
    recorder = Recorder()
    with (
        expected_protocol([], "adept.motion", recorder) as motion,
        expected_protocol([(STOP_REQUEST, STOP_REPLY), (STOP_REQUEST, STOP_REPLY)], "adept.system", recorder) as system,
        expected_protocol([hand_pair("2T"), hand_pair("2T")], "barrett", recorder) as serial,
    ):
        executor = Executor(AdeptCobra(motion, system, facts.adept, heartbeat=False), BarrettHand(serial, facts.barrett, motor="2"), calibration, facts, recorder)
        executor.abort()
        with pytest.raises(ExecutionAborted, match="operator stop"):
            executor.run(trajectory([0.004, 0.0], [0.025, 0.0]))
