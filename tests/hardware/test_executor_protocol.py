"""The exact byte exchange of an approved one-segment plan (readiness, brake reset, start check,
the finger to its start, the descent, the segment, release, rise and return), and of its abort
paths. The hand's HI is not part of a plan: it is the operator's, once per power-up."""

from __future__ import annotations

import pytest

from hardware.adept.driver import AdeptCobra
from hardware.adept.simple_message import CobraPose
from hardware.barrett.driver import BarrettHand
from hardware.errors import AdeptFailure, BarrettHandError, ExecutionAborted, NotReady
from hardware.executor import Executor
from hardware.expected_protocol import expected_protocol
from hardware.recorder import Recorder
from conftest import small_paths
from hardware.trajectory import Trajectory

from test_adept_protocol import (
    BRAKE_RESET_REPLY,
    BRAKE_RESET_REQUEST,
    POSE_REQUEST,
    READY,
    STATUS_REQUEST,
    STOP_REPLY,
    STOP_REQUEST,
    cart_line_reply_bytes,
    cart_line_request_bytes,
    pose_reply,
    status_reply,
)

HOME = CobraPose(400.0, 0.0, 300.0, 0.0, 180.0, 0.0)
START = CobraPose(400.0, 0.0, 200.0, 0.0, 180.0, 0.0)
END = CobraPose(404.0, 0.0, 200.0, 0.0, 180.0, 0.0)
ABOVE_END = CobraPose(404.0, 0.0, 300.0, 0.0, 180.0, 0.0)
APPROACH_MM_S = 20.0
LATCHED = READY.__class__(**{**READY.__dict__, "motion_possible": 0})

# STATUS (ready but for the brake latch a disconnect left), BRAKE_RESET, STATUS again, the start pose.
READINESS = [
    (STATUS_REQUEST, status_reply(LATCHED)),
    (BRAKE_RESET_REQUEST, BRAKE_RESET_REPLY),
    (STATUS_REQUEST, status_reply(READY)),
    (POSE_REQUEST, pose_reply(HOME)),
]


def hand_pair(command: str, output: str = "") -> tuple[bytes, bytes]:
    body = f"\n\r{output}" if output else ""
    return (f"{command}\r".encode(), f"{command}{body}\n\r=> ".encode())


HAND_SETUP = [hand_pair("2FGET P", "300"), hand_pair("2FGET OT", "0"), hand_pair("2FGET CT", "17800"), hand_pair("2FSET HSG 180")]


def hand_move(velocity: int, counts: int, reached: int) -> list[tuple[bytes, bytes]]:
    return [
        hand_pair(f"2FSET MCV {velocity}"),
        hand_pair(f"2FSET MOV {velocity}"),
        hand_pair(f"2M {counts}"),
        hand_pair("2FGET P", str(reached)),
    ]


FINGER_TO_START = hand_move(31, 9300, 9300)


def arm_line(
    seq: int, start: CobraPose, target: CobraPose, speed: float, reached: CobraPose | None = None, result: int = 0
) -> tuple[list, list]:
    """A supervised line: the start pose read on SYSTEM, the CART_LINE and its reply on MOTION."""
    code = 1 if result == 0 else 2
    return (
        [(POSE_REQUEST, pose_reply(start))],
        [(cart_line_request_bytes(seq, target, speed, 50.0), cart_line_reply_bytes(seq, code, result, reached or target))],
    )


def trajectory(f1_end: list[float], f2_end: list[float]) -> Trajectory:
    return Trajectory.from_paths(small_paths(f1=[[0.0, 0.0], f1_end], f2=[[0.03, 0.0], f2_end]), mode="straightened", speed_m_s=0.01)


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
    """Readiness and brake reset, start check, limits, the finger to its start, the descent, the
    segment (both devices), release, rise and return home: each byte as the devices see it."""
    lines = [
        arm_line(0, HOME, START, APPROACH_MM_S),
        arm_line(1, START, END, 8.0),
        arm_line(2, END, ABOVE_END, APPROACH_MM_S),
        arm_line(3, ABOVE_END, HOME, APPROACH_MM_S),
    ]
    system = READINESS + [frame for poses, _ in lines for frame in poses] + [(POSE_REQUEST, pose_reply(HOME))]
    motion = [frame for _, moves in lines for frame in moves]
    hand = HAND_SETUP + FINGER_TO_START + hand_move(16, 10950, 10948) + hand_move(31, 300, 300) + [hand_pair("2FGET P", "300")]
    report, recorder = run(calibration, facts, motion, system, hand, trajectory([0.004, 0.0], [0.025, 0.0]))
    assert report.segments_completed == 1 and report.final_counts == 300
    assert report.final_pose.z_mm == pytest.approx(300.0)
    assert all(r.data != b"2T\r" and b"HI" not in r.data for r in recorder.records(direction="tx"))


@pytest.mark.parametrize(("field", "value", "named"), [("drives_powered", 0, "drives"), ("e_stopped", 1, "e-stop"), ("mode", 1, "MANUAL")])
def test_a_controller_not_ready_gets_no_brake_reset_and_no_motion(calibration, facts, field, value, named):
    status = READY.__class__(**{**READY.__dict__, field: value})
    system = [(STATUS_REQUEST, status_reply(status)), (STOP_REQUEST, STOP_REPLY)]
    outcome, recorder = run(calibration, facts, [], system, [hand_pair("2T")], trajectory([0.004, 0.0], [0.025, 0.0]))
    assert isinstance(outcome, ExecutionAborted) and isinstance(outcome.cause, NotReady) and named in str(outcome.cause)
    assert [r.data for r in recorder.records(direction="tx") if r.device == "barrett"] == [b"2T\r"]


def test_arm_not_at_home_moves_nothing(calibration, facts):
    system = READINESS[:-1] + [(POSE_REQUEST, pose_reply(START)), (STOP_REQUEST, STOP_REPLY)]
    outcome, recorder = run(calibration, facts, [], system, [hand_pair("2T")], trajectory([0.004, 0.0], [0.025, 0.0]))
    assert isinstance(outcome, ExecutionAborted) and "100.0 mm from where the plan starts" in str(outcome.cause)
    assert [r.data for r in recorder.records(direction="tx") if r.device == "barrett"] == [b"2T\r"]


def test_finger_not_at_home_moves_nothing(calibration, facts):
    """After a power cycle the finger is not where the plan starts: refused, with the fix named."""
    system = READINESS + [(STOP_REQUEST, STOP_REPLY)]
    outcome, recorder = run(
        calibration, facts, [], system, [hand_pair("2FGET P", "0"), hand_pair("2T")], trajectory([0.004, 0.0], [0.025, 0.0])
    )
    assert isinstance(outcome, ExecutionAborted) and "initialise it (HI)" in str(outcome.cause)
    assert [r.data for r in recorder.records(direction="tx") if r.device == "barrett"] == [b"2FGET P\r", b"2T\r"]


def test_arm_failure_stops_both_and_sends_nothing_more(calibration, facts):
    descend, segment = arm_line(0, HOME, START, APPROACH_MM_S), arm_line(1, START, END, 10.0, reached=START, result=1)
    system = READINESS + descend[0] + segment[0] + [(STOP_REQUEST, STOP_REPLY)]
    hand = HAND_SETUP + FINGER_TO_START + [hand_pair("2T")]
    outcome, _ = run(calibration, facts, descend[1] + segment[1], system, hand, trajectory([0.004, 0.0], [0.03, 0.0]))
    assert isinstance(outcome, ExecutionAborted) and outcome.segment_index == 0
    assert isinstance(outcome.cause, AdeptFailure) and outcome.cause.result == 1


def test_hand_error_stops_both_and_sends_nothing_more(calibration, facts):
    descend = arm_line(0, HOME, START, APPROACH_MM_S)
    system = READINESS + descend[0] + [(STOP_REQUEST, STOP_REPLY)]
    hand = (
        HAND_SETUP
        + FINGER_TO_START
        + [
            hand_pair("2FSET MCV 17"),
            hand_pair("2FSET MOV 17"),
            (b"2M 10950\r", b"2M 10950\n\rERR 16\n\r=> "),
            hand_pair("2T"),
        ]
    )
    outcome, _ = run(calibration, facts, descend[1], system, hand, trajectory([0.0, 0.0], [0.025, 0.0]))
    assert isinstance(outcome, ExecutionAborted)
    assert isinstance(outcome.cause, BarrettHandError) and outcome.cause.code == 16


def test_operator_abort_before_start_sends_only_stops(calibration, facts):
    recorder = Recorder()
    with (
        expected_protocol([], "adept.motion", recorder) as motion,
        expected_protocol([(STOP_REQUEST, STOP_REPLY), (STOP_REQUEST, STOP_REPLY)], "adept.system", recorder) as system,
        expected_protocol([hand_pair("2T"), hand_pair("2T")], "barrett", recorder) as serial,
    ):
        executor = Executor(
            AdeptCobra(motion, system, facts.adept, heartbeat=False),
            BarrettHand(serial, facts.barrett, motor="2"),
            calibration,
            facts,
            recorder,
        )
        executor.abort()
        with pytest.raises(ExecutionAborted, match="operator stop"):
            executor.run(trajectory([0.004, 0.0], [0.025, 0.0]))
