"""Exact byte exchanges of the BH8-262 driver, on the expected-protocol transport."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import pytest

from hardware.barrett.driver import BarrettHand, FingerStopped
from hardware.errors import BarrettHandError, DeviceLimitError, LinkTimeout, MotionStopped, ProtocolError
from hardware.expected_protocol import ExpectedProtocolTransport, ProtocolMismatch, expected_protocol
from hardware.transport import Transport


def test_wake_initialize_setup_and_move_exchange(facts):
    script = [
        (b"\r", b"\n\r=> "),
        (b"2FSET HSG 180\r", b"2FSET HSG 180\n\r=> "),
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
        hand.wake()
        hand.initialize(180)
        assert hand.read_limits().close_counts == 17800
        hand.set_strain_limit(180)
        hand.set_velocity(40, 40)
        assert hand.move_to(9300, tolerance_counts=5) == 9296


def test_wake_is_a_bare_cr_and_drops_stale_input(facts):
    script = [(None, b"stale\n\r=> "), (b"\r", b"\n\r=> ")]
    with expected_protocol(script, device="barrett") as transport:
        BarrettHand(transport, facts.barrett, motor="2").wake()


def test_reset_is_wake_then_reset_with_banner(facts):
    script = [(b"\r", b"\n\r=> "), (b"RESET\r", b"RESET\n\rBarrettHand Firmware\nVersion 4.4\n\r=> ")]
    with expected_protocol(script, device="barrett") as transport:
        BarrettHand(transport, facts.barrett, motor="2").reset()


def test_initialize_refuses_a_disabling_strain_stop_before_any_byte(facts):
    with expected_protocol([]) as transport:
        with pytest.raises(DeviceLimitError, match="HSG 256"):
            BarrettHand(transport, facts.barrett, motor="2").initialize(256)


def test_initialize_stops_before_hi_when_hsg_is_refused_by_the_hand(facts):
    with expected_protocol([(b"2FSET HSG 180\r", b"2FSET HSG 180\n\rERR 128\n\r=> ")]) as transport:
        with pytest.raises(BarrettHandError, match="invalid value"):
            BarrettHand(transport, facts.barrett, motor="2").initialize(180)


class PacedProtocol(ExpectedProtocolTransport):
    """Waits for a reply like a real link (the base class times out at once when none is pending),
    so that a stop written from another thread can release the rest of a move's reply."""

    def _read_some(self, max_size, timeout_s):
        deadline = time.monotonic() + timeout_s
        while not self._pending and time.monotonic() < deadline:
            time.sleep(0.002)
        return super()._read_some(max_size, timeout_s)

    def _fill(self, deadline, waiting_for):
        Transport._fill(self, deadline, waiting_for)


LIMITS = [(b"2FGET OT\r", b"2FGET OT\n\r0\n\r=> "), (b"2FGET CT\r", b"2FGET CT\n\r17800\n\r=> ")]


@pytest.mark.parametrize(
    "after_stop",
    [
        pytest.param(b"\n\r=> 2T\n\r=> ", id="echo-after-the-motion"),
        pytest.param(b"2T\n\r=> \n\r=> ", id="echo-at-once"),
        pytest.param(b"2T\n\rERR 16\n\r=> \n\r=> ", id="echo-at-once-and-err-16"),
        pytest.param(b"\n\r2T=> \n\r=> ", id="echo-inside-the-reply"),
    ],
)
def test_stop_during_a_move_accepts_the_stop_echo_wherever_it_lands(facts, after_stop):
    script = [
        *LIMITS,
        (b"2M 9000\r", b"2M 9000"),  # the move runs: only its echo has come back
        (b"2T\r", after_stop),
        (b"2FGET P\r", b"2FGET P\n\r4100\n\r=> "),
        (b"2FGET P\r", b"2FGET P\n\r4100\n\r=> "),
    ]
    transport = PacedProtocol(script, device="barrett")
    hand = BarrettHand(transport, replace(facts.barrett, read_timeout_s=2.0), motor="2")
    hand.read_limits()
    outcome: list[BaseException] = []
    mover = threading.Thread(target=lambda: _capture(outcome, hand.move_to, 9000))
    mover.start()
    _wait_for(lambda: transport._script[0][0] == b"2T\r")
    hand.stop()
    mover.join(timeout=3.0)
    assert isinstance(outcome[0], FingerStopped) and outcome[0].requested
    assert outcome[0].position_counts == 4100
    assert hand.position_counts() == 4100  # the stream is in step after the stop
    transport.check()


def test_a_stop_echo_without_a_stop_is_still_malformed(facts):
    with expected_protocol([*LIMITS, (b"2M 9000\r", b"2M 90002T\n\r=> ")]) as transport:
        hand = BarrettHand(transport, facts.barrett, motor="2")
        hand.read_limits()
        with pytest.raises(ProtocolError, match="not framed"):
            hand.move_to(9000)
        transport.discard_input()


def test_a_stop_written_before_a_command_is_read_before_its_echo(facts):
    script = [(b"2T\r", b"2T\n\r=> "), (b"2FGET P\r", b"2FGET P\n\r5\n\r=> ")]
    with expected_protocol(script) as transport:
        hand = BarrettHand(transport, facts.barrett, motor="2")
        # Another thread holds the command (between its last read and its return) when the stop comes.
        with hand._command_lock:
            hand.stop()
        assert hand.position_counts() == 5


def _capture(outcome: list[BaseException], function, *args) -> None:
    try:
        function(*args)
    except BaseException as exc:  # noqa: BLE001 - handed to the test thread
        outcome.append(exc)


def _wait_for(condition, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.002)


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
