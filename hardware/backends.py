"""Open a matched pair of devices (arm, finger): the drivers (``AdeptCobra``, ``BarrettHand``) over
the simulated rig's in-process loopback (default), or over the real links.

The emulators are reached as real devices too: ``real_devices(adept_host="127.0.0.1", ...)`` with
the emulator's ports and pty path. Every exit path closes both devices, which stops them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager

from hardware.adept.driver import AdeptCobra
from hardware.barrett.driver import BarrettHand
from hardware.calibration import RigCalibration
from hardware.errors import ConfigurationError
from hardware.facts import DeviceFacts
from hardware.gate import MotionGate
from hardware.recorder import Recorder
from hardware.simulated import SimulatedRig
from hardware.transport import LoopbackTransport, SerialTransport, TcpTransport, Transport


def _drivers(
    stack: ExitStack,
    motion: Transport,
    system: Transport,
    serial: Transport,
    connect_system: Callable[[], Transport],
    calibration: RigCalibration,
    facts: DeviceFacts,
) -> tuple[AdeptCobra, BarrettHand]:
    """Both drivers on their open transports, closed by ``stack``; the hand woken with a bare CR, never
    RESET (which would undo its initialisation); SYSTEM reconnected through ``connect_system`` by the
    arm's driver after a heartbeat failure."""
    arm = stack.enter_context(AdeptCobra(motion, system, facts.adept, reconnect_system=connect_system))
    hand = stack.enter_context(BarrettHand(serial, facts.barrett, motor=calibration.barrett.motor))
    hand.wake()
    return arm, hand


@contextmanager
def simulated_devices(
    calibration: RigCalibration,
    facts: DeviceFacts,
    recorder: Recorder,
    *,
    rig: SimulatedRig | None = None,
    time_scale: float = 1.0,
    contact_counts: int | None = None,
    gate: MotionGate | None = None,
) -> Iterator[tuple[AdeptCobra, BarrettHand]]:
    """The drivers on ``rig`` (default: a simulated rig of their own, at home, the hand initialised,
    ``time_scale`` times faster than real time, strain from ``contact_counts``); with ``gate``, every
    byte but a stop is written through it."""
    with ExitStack() as stack:
        simulated = rig or stack.enter_context(
            SimulatedRig(calibration, facts, hand_initialized=True, time_scale=time_scale, contact_counts=contact_counts)
        )

        def connect_system() -> Transport:
            return LoopbackTransport(simulated.arm.connect("system"), device="adept.system", recorder=recorder, gate=gate)

        motion = stack.enter_context(
            LoopbackTransport(simulated.arm.connect("motion"), device="adept.motion", recorder=recorder, gate=gate)
        )
        system = stack.enter_context(connect_system())
        serial = stack.enter_context(LoopbackTransport(simulated.hand.attach(), device="barrett", recorder=recorder, gate=gate))
        yield _drivers(stack, motion, system, serial, connect_system, calibration, facts)


@contextmanager
def real_devices(
    calibration: RigCalibration,
    facts: DeviceFacts,
    recorder: Recorder,
    *,
    adept_host: str,
    barrett_port: str,
    motion_port: int | None = None,
    system_port: int | None = None,
    gate: MotionGate | None = None,
) -> Iterator[tuple[AdeptCobra, BarrettHand]]:
    """Connect to the Cobra's V+ server and the hand's serial port; both must be named explicitly.
    With ``gate``, every byte but a stop is written through it (the console's stop latch)."""
    if not adept_host or not barrett_port:
        raise ConfigurationError("real devices need an explicit Adept host and Barrett serial port")
    adept, barrett = facts.adept, facts.barrett

    def connect_system() -> Transport:
        return TcpTransport(
            adept_host,
            system_port or adept.system_port,
            connect_timeout_s=adept.connect_timeout_s,
            device="adept.system",
            recorder=recorder,
            gate=gate,
        )

    with ExitStack() as stack:
        motion = stack.enter_context(
            TcpTransport(
                adept_host,
                motion_port or adept.motion_port,
                connect_timeout_s=adept.connect_timeout_s,
                device="adept.motion",
                recorder=recorder,
                gate=gate,
            )
        )
        system = stack.enter_context(connect_system())
        serial = stack.enter_context(
            SerialTransport(
                barrett_port,
                baud=barrett.baud,
                bytesize=barrett.bytesize,
                parity=barrett.parity,
                stopbits=barrett.stopbits,
                device="barrett",
                recorder=recorder,
                gate=gate,
            )
        )
        yield _drivers(stack, motion, system, serial, connect_system, calibration, facts)
