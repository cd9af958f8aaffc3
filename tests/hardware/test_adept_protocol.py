"""Exact simple_message frames of the Cobra driver, on expected-protocol transports."""

from __future__ import annotations

import struct

import pytest

from hardware.adept.driver import AdeptCobra
from hardware.adept.simple_message import CartLineReply, Codec, CobraPose, CommType, Frame, ReplyCode
from hardware.errors import AdeptFailure, EmergencyStop, LinkTimeout, MotionStopped, ProtocolError
from hardware.expected_protocol import expected_protocol

PING_REQUEST = bytes.fromhex("0c000000" "01000000" "02000000" "00000000")
PING_REPLY = bytes.fromhex("0c000000" "01000000" "03000000" "01000000")
STOP_REQUEST = bytes.fromhex("40000000" "0b000000" "02000000" "00000000" "fcffffff") + bytes(48)
STOP_REPLY = bytes.fromhex("40000000" "0b000000" "03000000" "01000000" "fcffffff") + bytes(48)
POSE = CobraPose(402.0, 0.0, 200.0, 0.0, 180.0, 0.0)


def cart_line_request_bytes(seq: int, pose: CobraPose, speed: float, accel: float) -> bytes:
    body = struct.pack("<i6fffi", seq, *pose.as_tuple(), speed, accel, 0)
    return struct.pack("<iiii", 12 + 40, 1201, 2, 0) + body


def cart_line_reply_bytes(seq: int, code: int, result: int, pose: CobraPose) -> bytes:
    return struct.pack("<iiii", 12 + 32, 1201, 3, code) + struct.pack("<ii6f", seq, result, *pose.as_tuple())


def arm(motion, system, facts) -> AdeptCobra:
    return AdeptCobra(motion, system, facts.adept, heartbeat=False)


def test_ping_and_stop_frames_are_exact(facts):
    with expected_protocol([]) as motion, expected_protocol([(PING_REQUEST, PING_REPLY), (STOP_REQUEST, STOP_REPLY)]) as system:
        driver = arm(motion, system, facts)
        driver.ping()
        driver.stop()


def test_stop_request_is_seq_minus_4_with_length_64(facts):
    codec = Codec("little", facts.adept.cart_line_msg_type, facts.adept.cart_pose_msg_type)
    encoded = codec.encode(codec.stop_request())
    assert struct.unpack("<iiiii", encoded[:20]) == (64, 11, 2, 0, -4)
    assert len(encoded) == 68


def test_status_request_and_reply(facts):
    request = bytes.fromhex("0c000000" "0d000000" "02000000" "00000000")
    reply = struct.pack("<iiii", 40, 13, 3, 1) + struct.pack("<7i", 1, 0, 0, 0, 1, 2, 1)
    with expected_protocol([]) as motion, expected_protocol([(request, reply)]) as system:
        status = arm(motion, system, facts).status()
    assert (status.drives_powered, status.e_stopped, status.in_motion, status.mode) == (1, 0, 1, 2)


def test_cart_line_exchange_returns_reached_pose(facts):
    reached = CobraPose(401.9, 0.1, 200.0, 0.0, 180.0, 0.0)
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), cart_line_reply_bytes(0, 1, 0, reached))]
    with expected_protocol(script) as motion, expected_protocol([]) as system:
        got = arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0)
    assert got.x_mm == pytest.approx(401.9, abs=1e-4) and got.y_mm == pytest.approx(0.1, abs=1e-4)


@pytest.mark.parametrize(
    ("result", "error", "text"),
    [(1, AdeptFailure, "not reachable"), (2, MotionStopped, "stopped"), (3, EmergencyStop, "emergency stop"), (9, AdeptFailure, "no meaning")],
)
def test_failure_results_raise_typed_errors(facts, result, error, text):
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), cart_line_reply_bytes(0, 2, result, POSE))]
    with expected_protocol(script) as motion, expected_protocol([]) as system:
        with pytest.raises(error, match=text):
            arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0)


def test_bad_length_is_a_protocol_error(facts):
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), struct.pack("<i", 9999) + bytes(12))]
    with expected_protocol(script) as motion, expected_protocol([]) as system:
        with pytest.raises(ProtocolError, match="LENGTH 9999"):
            arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0)
        motion.discard_input()


def test_reply_for_another_seq_is_a_protocol_error(facts):
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), cart_line_reply_bytes(7, 1, 0, POSE))]
    with expected_protocol(script) as motion, expected_protocol([]) as system:
        with pytest.raises(ProtocolError, match="seq 7"):
            arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=1.0)


def test_silent_controller_times_out(facts):
    script = [(cart_line_request_bytes(0, POSE, 6.5, 50.0), None)]
    with expected_protocol(script) as motion, expected_protocol([]) as system:
        with pytest.raises(LinkTimeout, match="not answered"):
            arm(motion, system, facts).move_line(POSE, 6.5, 50.0, timeout_s=0.05)


def test_codec_round_trips_in_both_byte_orders(facts):
    for order in ("little", "big"):
        codec = Codec(order, 1201, 1202)
        reply = CartLineReply(3, 2, POSE)
        frame = Frame(1201, CommType.SERVICE_REPLY, ReplyCode.FAILURE, codec.cart_line_reply_body(reply))
        with expected_protocol([(None, codec.encode(frame))]) as transport:
            parsed = codec.read_frame(transport, 0.1)
        assert parsed == frame and codec.parse_cart_line_reply(parsed.body) == reply
    assert Codec("big", 1201, 1202).encode(Frame(1, 2, 0)) == bytes.fromhex("0000000c" "00000001" "00000002" "00000000")
