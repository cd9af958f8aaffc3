"""Exact byte exchanges of the BH8-262 driver, on the expected-protocol transport."""

from __future__ import annotations

import pytest

from hardware.barrett.driver import BarrettHand
from hardware.errors import BarrettHandError, DeviceLimitError, LinkTimeout, MotionStopped, ProtocolError
from hardware.expected_protocol import ProtocolMismatch, expected_protocol


def test_reset_setup_and_move_exchange(facts):
    script = [
        (b"\r", b"\n\r=> "),
        (b"RESET\r", b"RESET\n\rBarrettHand Firmware\nVersion 4.4\n\r=> "),
        (b"2HI\r", b"2HI\n\r=> "),
        (b"2FGET OT\r", b"2FGET OT\n\r0\n\r=> "),
        (b"2FGET CT\r", b"2FGET CT\n\r17800\n\r=> "),
        (b"2FSET HSG 180\r", b"2FSET HSG 180\n\r=> "),
        (b"2FSET MCV 40\r", b"2FSET MCV 40\n\r=> "),
        (b"2FSET MOV 40\r", b"2FSET MOV 40\n\r=> "),
        (b"2M 9300\r", b"2M 9300\n\r=> "),
        (b"2FGET P\r", b"2FGET P\n\r9296\n\r=> "),
    ]
    with expected_protocol(script, device="barrett") as transport:
        hand = BarrettHand(transport, facts.barrett, motor="2")
        hand.reset()
        hand.initialize()
        assert hand.read_limits().close_counts == 17800
        hand.set_strain_limit(180)
        hand.set_velocity(40, 40)
        assert hand.move_to(9300, tolerance_counts=5) == 9296


def test_helper_fails_on_leftover_pairs(facts):
    with pytest.raises(ProtocolMismatch, match="left over"):
        with expected_protocol([(b"2FGET P\r", b"2FGET P\n\r5\n\r=> "), (b"2T\r", b"2T\n\r=> ")]) as transport:
            assert BarrettHand(transport, facts.barrett, motor="2").position_counts() == 5


def test_helper_fails_on_a_different_command(facts):
    with pytest.raises(ProtocolMismatch, match="expected b'2T"):
        with expected_protocol([(b"2T\r", b"2T\n\r=> ")]) as transport:
            with pytest.raises(Exception):
                BarrettHand(transport, facts.barrett, motor="2").command("1T")


def test_err_reply_is_a_typed_error_with_meaning(facts):
    with expected_protocol([(b"2M 9300\r", b"2M 9300\n\rERR 20\n\r=> ")]) as transport:
        hand = BarrettHand(transport, facts.barrett, motor="2")
        with pytest.raises(BarrettHandError) as info:
            hand.command("2M 9300")
    assert info.value.code == 20
    assert info.value.flags == (4, 16)
    assert "motor not initialized" in str(info.value) and "could not reach position" in str(info.value)


def test_garbage_in_reply_is_a_protocol_error(facts):
    with expected_protocol([(b"2FGET P\r", b"2FGET P\x00\xfe#\n\r5\n\r=> ")]) as transport:
        with pytest.raises(ProtocolError, match="non-printable"):
            BarrettHand(transport, facts.barrett, motor="2").position_counts()


def test_wrong_echo_is_a_protocol_error(facts):
    with expected_protocol([(b"2FGET P\r", b"2FGET Q\n\r5\n\r=> ")]) as transport:
        with pytest.raises(ProtocolError, match="echo"):
            BarrettHand(transport, facts.barrett, motor="2").position_counts()
        transport.discard_input()


def test_silent_hand_times_out(facts):
    with expected_protocol([(b"2FGET P\r", None)]) as transport:
        with pytest.raises(LinkTimeout):
            BarrettHand(transport, facts.barrett, motor="2").position_counts()


def test_move_refused_outside_ot_ct_before_any_byte(facts):
    script = [(b"2FGET OT\r", b"2FGET OT\n\r0\n\r=> "), (b"2FGET CT\r", b"2FGET CT\n\r17000\n\r=> ")]
    with expected_protocol(script) as transport:
        hand = BarrettHand(transport, facts.barrett, motor="2")
        hand.read_limits()
        with pytest.raises(DeviceLimitError, match="outside"):
            hand.move_to(17001)


def test_strain_limit_that_disables_the_stop_is_refused(facts):
    with expected_protocol([]) as transport:
        with pytest.raises(DeviceLimitError, match="HSG 255"):
            BarrettHand(transport, facts.barrett, motor="2").set_strain_limit(255)


def test_short_move_is_reported_as_stopped(facts):
    script = [
        (b"2FGET OT\r", b"2FGET OT\n\r0\n\r=> "),
        (b"2FGET CT\r", b"2FGET CT\n\r17800\n\r=> "),
        (b"2M 9000\r", b"2M 9000\n\r=> "),
        (b"2FGET P\r", b"2FGET P\n\r7000\n\r=> "),
    ]
    with expected_protocol(script) as transport:
        hand = BarrettHand(transport, facts.barrett, motor="2")
        hand.read_limits()
        with pytest.raises(MotionStopped, match="ended at 7000"):
            hand.move_to(9000, tolerance_counts=30)


def test_close_sends_stop(facts):
    with expected_protocol([(b"2T\r", b"2T\n\r=> ")]) as transport:
        with BarrettHand(transport, facts.barrett, motor="2"):
            pass
    assert transport.closed
