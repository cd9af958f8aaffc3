"""The configured rig: calibration, device facts, the device backend, and trajectory validation."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass

from hardware.backends import real_devices, simulated_devices
from hardware.calibration import RigCalibration, load_calibration
from hardware.devices import ArmDevice, FingerDevice
from hardware.errors import TrajectoryValidationError
from hardware.facts import DeviceFacts, load_facts
from hardware.plan import compile_plan
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory

from app.server.schemas import FingerMotion, ValidationReport, ViolationPublic
from app.server.settings import ServerSettings

DEVICE_OF_FINGER = {"F1": "Adept Cobra 600 (arm)", "F2": "Barrett BH8-262 finger (linear mechanism)"}


@dataclass(frozen=True)
class Rig:
    settings: ServerSettings
    calibration: RigCalibration
    facts: DeviceFacts

    @property
    def name(self) -> str:
        return self.calibration.name

    def devices(self, recorder: Recorder, *, initialize_hand: bool) -> AbstractContextManager[tuple[ArmDevice, FingerDevice]]:
        """Open both devices; closing them (every exit path) stops them."""
        if self.settings.backend == "simulated":
            return simulated_devices(self.calibration, self.facts, recorder, time_scale=self.settings.device_time_scale)
        return self._real(recorder, initialize_hand=initialize_hand)

    @contextmanager
    def _real(self, recorder: Recorder, *, initialize_hand: bool) -> Iterator[tuple[ArmDevice, FingerDevice]]:
        assert self.settings.adept_host is not None and self.settings.barrett_port is not None
        with real_devices(
            self.calibration, self.facts, recorder, adept_host=self.settings.adept_host,
            barrett_port=self.settings.barrett_port, motion_port=self.settings.adept_motion_port,
            system_port=self.settings.adept_system_port, reset_hand=initialize_hand,
        ) as (arm, hand):
            if initialize_hand:
                hand.initialize()
            yield arm, hand

    def stop_devices(self, recorder: Recorder) -> None:
        """Connect and send stop to both devices (start-up recovery, /stop with nothing running)."""
        with self.devices(recorder, initialize_hand=False) as (arm, finger):
            arm.stop()
            finger.stop()

    def validate(self, trajectory: Trajectory) -> ValidationReport:
        fingers = {name: _motion(trajectory, name) for name in ("F1", "F2")}
        try:
            plan = compile_plan(trajectory, self.calibration, self.facts)
        except TrajectoryValidationError as error:
            violations = [ViolationPublic(**v.__dict__) for v in error.violations]
            return ValidationReport(valid=False, rig=self.name, violations=violations,
                                    segment_count=trajectory.segment_count, duration_s=None, fingers=fingers)
        duration_s = sum(segment.duration_s for segment in plan.segments)
        return ValidationReport(valid=True, rig=self.name, violations=[], segment_count=len(plan.segments),
                                duration_s=round(duration_s, 3), fingers=fingers)


def _motion(trajectory: Trajectory, name: str) -> FingerMotion:
    path = trajectory.finger(name)
    travel_m = sum(segment.length_m for segment in path.segments)
    speed_m_s = max((segment.speed_m_s for segment in path.segments), default=0.0)
    return FingerMotion(
        device=DEVICE_OF_FINGER[name], travel_mm=round(travel_m * 1000.0, 4), max_speed_mm_s=round(speed_m_s * 1000.0, 4),
        start_scene_m=[round(v, 9) for v in path.start_scene_m], end_scene_m=[round(v, 9) for v in path.end_scene_m],
    )


def load_rig(settings: ServerSettings) -> Rig:
    return Rig(settings, load_calibration(settings.rig_file), load_facts())

