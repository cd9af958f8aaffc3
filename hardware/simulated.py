"""The simulated rig (the default backend): the real drivers over an in-process loopback to the emulators.

Nothing leaves the process and nothing is forged: a device session connects ``AdeptCobra`` and
``BarrettHand`` through ``LoopbackTransport`` socket pairs to an ``AdeptEmulator`` (no ports) and a
``BarrettEmulator`` (no pty), so the simulated path runs the drivers' code (their checks, framing,
stop handling and supervision, and the gate in their transports) and leaves the drivers' log.

The emulators outlive the sessions, as a real rig outlives one execution: where the arm is, where the
finger is and whether the hand was initialised since power-up, and the controller's brake latch
(set by every stop and every disconnect, released by the next execution's BRAKE_RESET). Tests read
what the emulated devices received and did from ``arm`` and ``hand``.
"""

from __future__ import annotations

from hardware.adept.emulator import AdeptEmulator
from hardware.adept.simple_message import CobraPose
from hardware.barrett.emulator import BarrettEmulator, motor_key
from hardware.calibration import RigCalibration
from hardware.facts import DeviceFacts


class SimulatedRig:
    """Both emulators, in this process. ``hand_initialized=False`` is the hand just after power-up
    (HI needed, the finger at 0 counts); otherwise it is initialised at ``finger_counts`` (default:
    the calibration's home counts). The arm starts at ``arm_pose`` (default: the calibration's home).
    ``time_scale``: motions run this many times faster than real time. ``contact_counts``: the finger
    position (counts) where the strain starts rising, as against an object; None for none."""

    def __init__(
        self,
        calibration: RigCalibration,
        facts: DeviceFacts,
        *,
        hand_initialized: bool,
        arm_pose: CobraPose | None = None,
        finger_counts: int | None = None,
        time_scale: float = 1.0,
        contact_counts: int | None = None,
    ) -> None:
        self.motor = motor_key(calibration.barrett.motor)
        self.arm = AdeptEmulator(
            facts.adept,
            facts.cobra,
            time_scale=time_scale,
            elbow=calibration.cobra.elbow,
            home=arm_pose or calibration.home.arm_pose(facts),
            listen=False,
        )
        self.hand = BarrettEmulator(
            facts.barrett, time_scale=time_scale, contact_counts=contact_counts, initialized=hand_initialized, loopback=True
        )
        if hand_initialized:
            self.hand.motors[self.motor].P = calibration.home.finger_counts if finger_counts is None else int(finger_counts)
        self._started = False

    def start(self) -> SimulatedRig:
        self.arm.start()
        self.hand.start()
        self._started = True
        return self

    def close(self) -> None:
        if self._started:
            self._started = False
            self.hand.close()
            self.arm.close()

    def __enter__(self) -> SimulatedRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def finger_counts(self) -> int:
        """Where the emulated finger is, in encoder counts."""
        return self.hand.motors[self.motor].P

    @property
    def hand_initialized(self) -> bool:
        return self.hand.motors[self.motor].initialized
