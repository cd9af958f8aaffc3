"""Exact simple_message frames of the Cobra driver, on expected-protocol transports."""

from __future__ import annotations

import struct
from dataclasses import replace

import pytest

from hardware.adept.driver import AdeptCobra, distance_to_segment_mm, readiness_problems
from hardware.adept.simple_message import (
    CartLineReply,
    CobraPose,
    Codec,
    CommType,
    Frame,
    ReplyCode,
    RobotStatus,
)
from hardware.errors import (
    AdeptFailure,
    EmergencyStop,
    GoalMissed,
    HeartbeatLost,
    LinkTimeout,
    MotionStopped,
    NotReady,
    ProtocolError,
)
from hardware.expected_protocol import ExpectedProtocolTransport, expected_protocol

PING_REQUEST = bytes.fromhex("0c000000010000000200000000000000")
PING_REPLY = bytes.fromhex("0c000000010000000300000001000000")
STOP_REQUEST = bytes.fromhex("400000000b0000000200000000000000fcffffff") + bytes(48)
STOP_REPLY = bytes.fromhex("400000000b0000000300000001000000fcffffff") + bytes(48)
BRAKE_RESET_REQUEST = bytes.fromhex("0c000000b30400000200000000000000")
BRAKE_RESET_REPLY = bytes.fromhex("0c000000b30400000300000001000000")
BRAKE_RESET_REFUSED = bytes.fromhex("0c000000b30400000300000002000000")
POSE_REQUEST = bytes.fromhex("0c000000b20400000200000000000000")
STATUS_REQUEST = bytes.fromhex("0c0000000d0000000200000000000000")
POSE = CobraPose(402.0, 0.0, 200.0, 0.0, 180.0, 0.0)
READY = RobotStatus(drives_powered=1, e_stopped=0, error_code=0, in_error=0, in_motion=0, mode=2, motion_possible=1)
# A move is written only after a fresh SYSTEM reply: each move below follows a PING.
FRESH = [(PING_REQUEST, PING_REPLY)]


def cart_line_request_bytes(seq: int, pose: CobraPose, speed: float, accel: float) -> bytes:
    body = struct.pack("<i6fffi", seq, *pose.as_tuple(), speed, accel, 0)
    return struct.pack("<iiii", 12 + 40, 1201, 2, 0) + body


def cart_line_reply_bytes(seq: int, code: int, result: int, pose: CobraPose) -> bytes:
    return struct.pack("<iiii", 12 + 32, 1201, 3, code) + struct.pack("<ii6f", seq, result, *pose.as_tuple())


def arm(motion, system, facts) -> AdeptCobra:
    return AdeptCobra(motion, system, facts.adept, heartbeat=False)


def fresh_arm(motion, system, facts) -> AdeptCobra:
    driver = arm(motion, system, facts)
    driver.ping()
    return driver


def status_reply(status: RobotStatus) -> bytes:
    fields = (
        status.drives_powered,
        status.e_stopped,
        status.error_code,
        status.in_error,
        status.in_motion,
        status.mode,
        status.motion_possible,
    )
    return struct.pack("<iiii", 40, 13, 3, 1) + struct.pack("<7i", *fields)


def pose_reply(pose: CobraPose) -> bytes:
    return struct.pack("<iiii", 36, 1202, 3, 1) + struct.pack("<6f", *pose.as_tuple())


def test_ping_and_stop_frames_are_exact(facts):
    with expected_protocol([]) as motion, expected_protocol([(PING_REQUEST, PING_REPLY), (STOP_REQUEST, STOP_REPLY)]) as system:
        driver = arm(motion, system, facts)
        driver.ping()
        driver.stop()


def test_stop_request_is_seq_minus_4_with_length_64(facts):
    codec = Codec.for_facts(facts.adept)
    encoded = codec.encode(codec.stop_request())
    assert struct.unpack("<iiiii", encoded[:20]) == (64, 11, 2, 0, -4)
    assert len(encoded) == 68


def test_status_request_and_reply(facts):
    request = bytes.fromhex("0c0000000d0000000200000000000000")
    reply = struct.pack("<iiii", 40, 13, 3, 1) + struct.pack("<7i", 1, 0, 0, 0, 1, 2, 1)
    with expected_protocol([]) as motion, expected_protocol([(request, reply)]) as system:
        status = arm(motion, system, facts).status()
    assert (status.drives_powered, status.e_stopped, status.in_motion, status.mode) == (1, 0, 1, 2)


def test_cart_line_exchange_returns_reached_pose(facts):
    reached = CobraPose(401.9, 0.1, 200.0, 0.0, 180.0, 0.0)
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), cart_line_reply_bytes(0, 1, 0, reached))]
    with expected_protocol(script) as motion, expected_protocol(FRESH) as system:
        got = fresh_arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0)
    assert got.x_mm == pytest.approx(401.9, abs=1e-4) and got.y_mm == pytest.approx(0.1, abs=1e-4)


@pytest.mark.parametrize(
    ("result", "error", "text"),
    [
        (1, AdeptFailure, "not reachable"),
        (2, MotionStopped, "stopped"),
        (3, EmergencyStop, "emergency stop"),
        (9, AdeptFailure, "no meaning"),
    ],
)
def test_failure_results_raise_typed_errors(facts, result, error, text):
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), cart_line_reply_bytes(0, 2, result, POSE))]
    with expected_protocol(script) as motion, expected_protocol(FRESH) as system:
        with pytest.raises(error, match=text):
            fresh_arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0)


def test_bad_length_is_a_protocol_error(facts):
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), struct.pack("<i", 9999) + bytes(12))]
    with expected_protocol(script) as motion, expected_protocol(FRESH) as system:
        with pytest.raises(ProtocolError, match="LENGTH 9999"):
            fresh_arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0)
        motion.discard_input()


def test_reply_for_another_seq_is_a_protocol_error(facts):
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), cart_line_reply_bytes(7, 1, 0, POSE))]
    with expected_protocol(script) as motion, expected_protocol(FRESH) as system:
        with pytest.raises(ProtocolError, match="seq 7"):
            fresh_arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0)


def test_silent_controller_times_out(facts):
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), None)]
    with expected_protocol(script) as motion, expected_protocol(FRESH) as system:
        with pytest.raises(LinkTimeout, match="not answered"):
            fresh_arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=0.05)


def test_codec_round_trips_in_both_byte_orders(facts):
    for order in ("little", "big"):
        codec = Codec(order, 1201, 1202, 1203)
        reply = CartLineReply(3, 2, POSE)
        frame = Frame(1201, CommType.SERVICE_REPLY, ReplyCode.FAILURE, codec.cart_line_reply_body(reply))
        with expected_protocol([(None, codec.encode(frame))]) as transport:
            parsed = codec.read_frame(transport, 0.1)
        assert parsed == frame and codec.parse_cart_line_reply(parsed.body) == reply
    assert Codec("big", 1201, 1202, 1203).encode(Frame(1, 2, 0)) == bytes.fromhex("0000000c000000010000000200000000")


def test_brake_reset_frames_are_exact(facts):
    assert Codec.for_facts(facts.adept).encode(Codec.for_facts(facts.adept).brake_reset_request()) == BRAKE_RESET_REQUEST
    with expected_protocol([]) as motion, expected_protocol([(BRAKE_RESET_REQUEST, BRAKE_RESET_REPLY)]) as system:
        arm(motion, system, facts).reset_brake()


def test_refused_brake_reset_is_an_adept_failure(facts):
    with expected_protocol([]) as motion, expected_protocol([(BRAKE_RESET_REQUEST, BRAKE_RESET_REFUSED)]) as system:
        with pytest.raises(AdeptFailure, match="BRAKE_RESET answered FAILURE"):
            arm(motion, system, facts).reset_brake()


def test_move_without_a_fresh_system_reply_writes_nothing(facts):
    with expected_protocol([]) as motion, expected_protocol([]) as system:
        with pytest.raises(HeartbeatLost, match="last SYSTEM reply"):
            arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0)


def test_failed_system_call_refuses_moves_until_brake_reset(facts):
    """A PING without reply drops SYSTEM; the move is refused with nothing written on MOTION."""
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), cart_line_reply_bytes(0, 1, 0, POSE))]
    with expected_protocol(script) as motion, expected_protocol([(PING_REQUEST, None)]) as system:
        driver = arm(motion, system, facts)
        with pytest.raises(LinkTimeout):
            driver.ping()
        assert system.closed
        with pytest.raises(HeartbeatLost, match="reset_brake"):
            driver.move_line(POSE, 6.5, 50.0, timeout_s=1.0)
        assert motion.recorder.records(direction="tx") == ()
        driver.system = ExpectedProtocolTransport([(BRAKE_RESET_REQUEST, BRAKE_RESET_REPLY), (PING_REQUEST, PING_REPLY)])
        driver.reset_brake()
        driver.ping()
        driver.move_line(POSE, 6.5, 50.0, timeout_s=1.0)
        driver.system.check()


def test_require_ready_reads_status_and_names_problems(facts):
    manual = RobotStatus(drives_powered=0, e_stopped=0, error_code=0, in_error=0, in_motion=0, mode=1, motion_possible=0)
    with expected_protocol([]) as motion, expected_protocol([(STATUS_REQUEST, status_reply(manual))]) as system:
        with pytest.raises(NotReady) as info:
            arm(motion, system, facts).require_ready()
    assert info.value.reasons == ("drives not powered", "mode MANUAL, not AUTO")
    with expected_protocol([]) as motion, expected_protocol([(STATUS_REQUEST, status_reply(READY))]) as system:
        assert arm(motion, system, facts).require_ready() == READY


@pytest.mark.parametrize(
    ("changes", "reasons"),
    [
        ({}, []),
        ({"drives_powered": 0, "motion_possible": 0}, ["drives not powered"]),
        ({"e_stopped": 1, "motion_possible": 0}, ["e-stop engaged"]),
        ({"mode": 1, "motion_possible": 0}, ["mode MANUAL, not AUTO"]),
        ({"error_code": -1021, "in_error": 1, "motion_possible": 0}, ["controller error code -1021"]),
        ({"in_motion": 1}, ["arm already in motion"]),
        ({"motion_possible": 0}, ["brake latched (BRAKE_RESET needed)"]),
        ({"drives_powered": -1, "mode": -1, "motion_possible": -1}, ["drive power unknown", "mode unknown", "motion possible unknown"]),
        (
            {"e_stopped": -1, "in_error": -1, "in_motion": -1},
            ["e-stop state unknown", "controller error state unknown", "motion state unknown"],
        ),
    ],
)
def test_readiness_problems(changes, reasons):
    assert readiness_problems(replace(READY, **changes)) == reasons


def test_latched_brake_may_be_accepted_before_a_reset():
    latched = replace(READY, motion_possible=0)
    assert readiness_problems(latched, brake_latched_ok=True) == []
    assert readiness_problems(replace(latched, e_stopped=1), brake_latched_ok=True) == ["e-stop engaged"]


def test_goal_tolerance_reads_the_start_pose_and_checks_the_reached_pose(facts):
    start = CobraPose(392.0, 0.0, 200.0, 0.0, 180.0, 0.0)
    short = CobraPose(400.5, 0.0, 200.0, 0.0, 180.0, 0.0)
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), cart_line_reply_bytes(0, 1, 0, short))]
    with expected_protocol(script) as motion, expected_protocol(FRESH + [(POSE_REQUEST, pose_reply(start))]) as system:
        with pytest.raises(GoalMissed, match="1.50 mm from its goal"):
            fresh_arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0, tolerance_mm=1.0)


def test_result_5_is_the_latched_brake(facts):
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), cart_line_reply_bytes(0, 2, 5, POSE))]
    with expected_protocol(script) as motion, expected_protocol(FRESH) as system:
        with pytest.raises(AdeptFailure, match="BRAKE_RESET first") as info:
            fresh_arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0)
    assert info.value.result == 5


def test_distance_to_segment():
    a, b = CobraPose(0, 0, 0, 0, 180, 0), CobraPose(10, 0, 0, 0, 180, 0)
    assert distance_to_segment_mm(CobraPose(5, 3, 0, 0, 180, 0), a, b) == pytest.approx(3.0)
    assert distance_to_segment_mm(CobraPose(13, 4, 0, 0, 180, 0), a, b) == pytest.approx(5.0)
    assert distance_to_segment_mm(CobraPose(-1, 0, 0, 0, 180, 0), a, a) == pytest.approx(1.0)
