"""Open a matched pair of devices (arm, finger): simulated (default), or drivers on real links.

The emulators are reached as real devices: ``real_devices(adept_host="127.0.0.1", ...)`` with
the emulator's ports and pty path. Every exit path closes both devices, which stops them.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack, contextmanager

from hardware.adept.driver import AdeptCobra
from hardware.barrett.driver import BarrettHand
from hardware.calibration import RigCalibration
from hardware.errors import ConfigurationError
from hardware.facts import DeviceFacts
from hardware.gate import MotionGate
from hardware.recorder import Recorder
from hardware.simulated import SimulatedBarrettFinger, SimulatedCobra, SimulatedRigState
from hardware.transport import SerialTransport, TcpTransport


def simulated_rig_state(calibration: RigCalibration, facts: DeviceFacts, *, hand_initialized: bool) -> SimulatedRigState:
    """A simulated rig at home; ``hand_initialized=False`` is the hand just after power-up (HI needed)."""
    counts = calibration.home.finger_counts if hand_initialized else 0
    return SimulatedRigState(calibration.home.arm_pose(facts), float(counts), hand_initialized)


@contextmanager
def simulated_devices(
    calibration: RigCalibration, facts: DeviceFacts, recorder: Recorder, *, state: SimulatedRigState | None = None,
    time_scale: float = 1.0, contact_counts: int | None = None, gate: MotionGate | None = None,
) -> Iterator[tuple[SimulatedCobra, SimulatedBarrettFinger]]:
    """Simulated devices over ``state`` (default: a rig at home whose hand was initialised)."""
    state = state or simulated_rig_state(calibration, facts, hand_initialized=True)
    arm = SimulatedCobra(facts.adept, facts.cobra, recorder, state, time_scale=time_scale, elbow=calibration.cobra.elbow,
                         gate=gate)
    finger = SimulatedBarrettFinger(
        facts.barrett, recorder, state, motor=calibration.barrett.motor, time_scale=time_scale,
        contact_counts=contact_counts, gate=gate,
    )
    try:
        finger.wake()
        yield arm, finger
    finally:
        arm.close()
        finger.close()


@contextmanager
def real_devices(
    calibration: RigCalibration, facts: DeviceFacts, recorder: Recorder, *, adept_host: str, barrett_port: str,
    motion_port: int | None = None, system_port: int | None = None, gate: MotionGate | None = None,
) -> Iterator[tuple[AdeptCobra, BarrettHand]]:
    """Connect to the Cobra's V+ server and the hand's serial port; both must be named explicitly.

    With ``gate``, every byte but a stop is written through it (the console's stop latch). The
    hand's prompt is woken with a bare CR, never RESET (which would undo its initialisation); the
    Cobra's SYSTEM link is reconnected by the driver after a heartbeat failure."""
    if not adept_host or not barrett_port:
        raise ConfigurationError("real devices need an explicit Adept host and Barrett serial port")
    adept = facts.adept
    with ExitStack() as stack:
        motion = stack.enter_context(TcpTransport(
            adept_host, motion_port or adept.motion_port, connect_timeout_s=adept.connect_timeout_s,
            device="adept.motion", recorder=recorder, gate=gate,
        ))

        def connect_system() -> TcpTransport:
            return TcpTransport(adept_host, system_port or adept.system_port, connect_timeout_s=adept.connect_timeout_s,
                                device="adept.system", recorder=recorder, gate=gate)

        system = stack.enter_context(connect_system())
        serial = stack.enter_context(SerialTransport(
            barrett_port, baud=facts.barrett.baud, bytesize=facts.barrett.bytesize, parity=facts.barrett.parity,
            stopbits=facts.barrett.stopbits, device="barrett", recorder=recorder, gate=gate,
        ))
        arm = stack.enter_context(AdeptCobra(motion, system, adept, reconnect_system=connect_system))
        hand = stack.enter_context(BarrettHand(serial, facts.barrett, motor=calibration.barrett.motor))
        hand.wake()
        yield arm, hand
