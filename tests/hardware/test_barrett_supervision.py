"""The BH8-262 driver against the emulated hand at real speed, over a serial pseudo-terminal.

Every test asserts on what the emulated hand received and did (its ``received`` lines and their
times, its motions, its motors' positions and flags), not only on what the driver believes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace

import pytest

from hardware.barrett.driver import BarrettHand, FingerStopped
from hardware.barrett.emulator import BarrettEmulator
from hardware.errors import BarrettHandError, DeviceLimitError, MotionStopped, StopEngaged
from hardware.gate import MotionGate
from hardware.recorder import Recorder
from hardware.transport import SerialTransport

# MCV 25 at the 5 ms sample time is 5000 counts/s: a 3000-count move takes 0.6 s.
VELOCITY = 25
TARGET = 3000


@pytest.fixture
def barrett_facts(facts):
    return replace(facts.barrett, read_timeout_s=3.0, stop_reply_timeout_s=0.5)


@contextmanager
def rig(
    barrett_facts,
    gate: MotionGate | None = None,
    **emulator_options,
) -> Iterator[tuple[BarrettEmulator, BarrettHand, Recorder]]:
    recorder = Recorder()
    with BarrettEmulator(barrett_facts, time_scale=1.0, **emulator_options) as emulator:
        transport = SerialTransport(
            emulator.slave_path,
            baud=barrett_facts.baud,
            bytesize=barrett_facts.bytesize,
            parity=barrett_facts.parity,
            stopbits=barrett_facts.stopbits,
            recorder=recorder,
            gate=gate,
        )
        hand = BarrettHand(transport, barrett_facts, motor="2")
        try:
            yield emulator, hand, recorder
        finally:
            transport.close()


def texts(emulator: BarrettEmulator) -> list[str]:
    return [text for _, text in emulator.received]


def wait_for(condition, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.002)


def in_thread(function, *args) -> tuple[threading.Thread, list[BaseException]]:
    outcome: list[BaseException] = []

    def run() -> None:
        try:
            function(*args)
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            outcome.append(exc)

    thread = threading.Thread(target=run)
    thread.start()
    return thread, outcome


@pytest.mark.parametrize("echo_during_motion", [False, True], ids=["echo-after-the-motion", "echo-at-once"])
def test_stop_during_a_real_speed_move_ends_it_between_start_and_target(barrett_facts, echo_during_motion):
    with rig(barrett_facts, initialized=True, echo_during_motion=echo_during_motion) as (emulator, hand, recorder):
        hand.read_limits()
        hand.set_velocity(VELOCITY, VELOCITY)
        mover, outcome = in_thread(hand.move_to, TARGET)
        wait_for(lambda: emulator.moving)
        time.sleep(0.2)
        hand.stop()
        mover.join(timeout=3.0)

        (motion,) = emulator.motions
        assert motion.command == "2M 3000" and motion.stopped
        reached = emulator.motors["2"].P
        assert 0 < reached < TARGET and motion.end_counts == {"2": reached}
        stops = [at for at, text in emulator.received if text == "2T"]
        assert len(stops) == 1 and motion.start_s < stops[0] <= motion.end_s
        (stopped,) = outcome
        assert isinstance(stopped, FingerStopped) and stopped.requested and stopped.position_counts == reached
        assert hand.position_counts() == reached  # a normal exchange: the stream is in step
        assert texts(emulator)[-3:] == ["2T", "2FGET P", "2FGET P"]
        # The echo variant put the stop's echo before the move's prompt on the wire.
        rx = [r.data for r in recorder.records(direction="rx")]
        assert (b"2T\n\r=> " in rx) is echo_during_motion


@pytest.mark.parametrize("initialized", [False, True])
def test_wake_sends_neither_reset_nor_hi_and_changes_nothing(barrett_facts, initialized):
    with rig(barrett_facts, initialized=initialized) as (emulator, hand, _):
        emulator.motors["2"].P = 5000
        hand.wake()
        assert hand.position_counts() == 5000
        assert texts(emulator) == ["2FGET P"]  # the bare CR is no command; nothing else came
        assert all(motor.initialized is initialized for motor in emulator.motors.values())
        assert emulator.hi_count == {"1": 0, "2": 0, "3": 0, "4": 0}
        assert [motor.P for motor in emulator.motors.values()] == [0, 5000, 0, 0]


def test_initialize_sets_the_strain_stop_before_hi(barrett_facts):
    with rig(barrett_facts, hi_duration_s=0.2) as (emulator, hand, _):
        emulator.motors["2"].P = 2500
        hand.initialize(180)
        assert texts(emulator) == ["2FSET HSG 180", "2HI"]
        assert emulator.hi_count == {"1": 0, "2": 1, "3": 0, "4": 0}
        motor = emulator.motors["2"]
        assert motor.HSG == 180 and motor.initialized and motor.P == 0
        assert not emulator.motors["1"].initialized


def test_initialize_refuses_a_disabling_strain_stop_and_sends_nothing(barrett_facts):
    with rig(barrett_facts) as (emulator, hand, _):
        with pytest.raises(DeviceLimitError, match="HSG 255"):
            hand.initialize(255)
        hand.position_counts()
        assert texts(emulator) == ["2FGET P"]
        assert emulator.hi_count["2"] == 0 and not emulator.motors["2"].initialized


def test_a_stop_under_the_latched_gate_reads_where_the_finger_stopped_and_sends_nothing_that_moves(barrett_facts):
    gate = MotionGate()
    with rig(barrett_facts, gate, initialized=True) as (emulator, hand, _):
        hand.read_limits()
        hand.set_velocity(VELOCITY, VELOCITY)
        mover, outcome = in_thread(hand.move_to, TARGET)
        wait_for(lambda: emulator.moving)
        time.sleep(0.1)
        gate.latch("operator stop")  # as the console does: latch, then stop
        hand.stop()
        mover.join(timeout=3.0)
        (stopped,) = outcome
        assert isinstance(stopped, FingerStopped) and emulator.motions[-1].stopped
        assert 0 < stopped.position_counts == emulator.motors["2"].P < TARGET  # FGET is a query: not held back
        assert texts(emulator)[-3:] == ["2M 3000", "2T", "2FGET P"]
        with pytest.raises(StopEngaged):
            hand.move_to(TARGET)
        assert texts(emulator)[-1] == "2FGET P"  # the refused move wrote nothing


def test_a_close_ended_by_the_strain_limit_reports_where_it_ended(barrett_facts):
    with rig(barrett_facts, initialized=True, contact_counts=1000, strain_per_count=0.1) as (emulator, hand, _):
        hand.read_limits()
        hand.set_strain_limit(100)
        hand.set_velocity(100, 100)
        with pytest.raises(FingerStopped) as info:
            hand.move_to(TARGET, tolerance_counts=10)
        assert not info.value.requested and info.value.position_counts == emulator.motors["2"].P == 2000
        assert texts(emulator)[-2:] == ["2M 3000", "2FGET P"] and not emulator.motions[-1].stopped


def test_stop_during_hi_leaves_the_motor_uninitialised(barrett_facts):
    with rig(barrett_facts, hi_duration_s=0.6) as (emulator, hand, _):
        worker, outcome = in_thread(hand.initialize, 180)
        wait_for(lambda: emulator.moving)
        hand.stop()
        worker.join(timeout=3.0)
        assert isinstance(outcome[0], MotionStopped)
        assert emulator.motions[-1].stopped and not emulator.motors["2"].initialized
        hand.read_limits()
        with pytest.raises(BarrettHandError) as info:
            hand.move_to(1000)
        assert info.value.code == 4


def test_a_move_before_hi_is_refused_by_the_hand(barrett_facts):
    with rig(barrett_facts) as (emulator, hand, _):
        hand.read_limits()
        with pytest.raises(BarrettHandError) as info:
            hand.move_to(1000)
        assert info.value.code == 4 and 4 in info.value.flags
        assert texts(emulator)[-1] == "2M 1000"
        assert emulator.motions == [] and emulator.motors["2"].P == 0
