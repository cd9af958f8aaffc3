"""The configured rig: calibration, device facts, the device backend, and trajectory validation."""

from __future__ import annotations

from contextlib import AbstractContextManager
from dataclasses import dataclass, field

from hardware.backends import real_devices, simulated_devices
from hardware.calibration import RigCalibration, load_calibration
from hardware.devices import ArmDevice, FingerDevice
from hardware.errors import TrajectoryValidationError
from hardware.facts import DeviceFacts, load_facts
from hardware.gate import MotionGate
from hardware.plan import BarrettMove, CobraMove, ExecutionPlan, compile_plan
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory

from app.server.schemas import (
    ArmMovePublic, FingerMotion, FingerMovePublic, PlanPublic, PlanStepPublic, ValidationReport, ViolationPublic,
)
from app.server.settings import ServerSettings

DEVICE_OF_FINGER = {"F1": "Adept Cobra 600 (arm)", "F2": "Barrett BH8-262 finger (linear mechanism)"}


@dataclass(frozen=True)
class Rig:
    """``gate`` is the rig's motion gate: every device opened here writes through it."""

    settings: ServerSettings
    calibration: RigCalibration
    facts: DeviceFacts
    gate: MotionGate = field(default_factory=MotionGate)

    @property
    def name(self) -> str:
        return self.calibration.name

    @property
    def identity(self) -> str:
        """What a plan is bound to besides its calibration: the rig and how it is driven."""
        if self.settings.backend == "simulated":
            return f"{self.name} (simulated)"
        return f"{self.name} (real: Cobra at {self.settings.adept_host}, Barrett at {self.settings.barrett_port})"

    def devices(self, recorder: Recorder, *, reset_hand: bool = True) -> AbstractContextManager[tuple[ArmDevice, FingerDevice]]:
        """Open both devices; closing them (every exit path) stops them. The hand's HI is the plan's."""
        if self.settings.backend == "simulated":
            return simulated_devices(self.calibration, self.facts, recorder, time_scale=self.settings.device_time_scale,
                                     gate=self.gate)
        assert self.settings.adept_host is not None and self.settings.barrett_port is not None
        return real_devices(
            self.calibration, self.facts, recorder, adept_host=self.settings.adept_host,
            barrett_port=self.settings.barrett_port, motion_port=self.settings.adept_motion_port,
            system_port=self.settings.adept_system_port, reset_hand=reset_hand, gate=self.gate,
        )

    def stop_devices(self, recorder: Recorder) -> None:
        """Connect and send stop to both devices (start-up recovery, /stop with nothing running)."""
        with self.devices(recorder, reset_hand=False) as (arm, finger):
            arm.stop()
            finger.stop()

    def plan(self, trajectory: Trajectory) -> ExecutionPlan:
        """The device plan for this rig, or ``TrajectoryValidationError``."""
        return compile_plan(trajectory, self.calibration, self.facts, rig=self.identity)

    def validate(self, trajectory: Trajectory) -> ValidationReport:
        fingers = {name: _motion(trajectory, name) for name in ("F1", "F2")}
        try:
            plan = self.plan(trajectory)
        except TrajectoryValidationError as error:
            violations = [ViolationPublic(**v.__dict__) for v in error.violations]
            return ValidationReport(valid=False, rig=self.name, violations=violations,
                                    segment_count=trajectory.segment_count, duration_s=None, fingers=fingers)
        duration_s = sum(segment.duration_s for segment in plan.segments)
        return ValidationReport(valid=True, rig=self.name, violations=[], segment_count=len(plan.segments),
                                duration_s=round(duration_s, 3), fingers=fingers)

    def plan_public(self, plan: ExecutionPlan) -> PlanPublic:
        steps = [PlanStepPublic(phase=s.phase, segment_index=s.index, arm=_arm_move(s.cobra),
                                finger=self._finger_move(s.barrett), duration_s=round(s.duration_s, 3)) for s in plan.steps]
        return PlanPublic(
            sha256=plan.sha256, calibration_sha256=plan.calibration_sha256, trajectory_sha256=plan.trajectory_sha256,
            rig=plan.rig, home_mm=[round(v, 3) for v in plan.home_pose.as_tuple()[:3]], initialize_hand=plan.initialize_hand,
            hsg=plan.hsg, steps=steps, arm_travel_mm=round(sum(s.arm.distance_mm for s in steps if s.arm), 3),
            finger_travel_mm=round(sum(s.finger.travel_mm for s in steps if s.finger), 3), duration_s=round(plan.duration_s, 3),
        )

    def _finger_move(self, move: BarrettMove | None) -> FingerMovePublic | None:
        if move is None:
            return None
        barrett = self.calibration.barrett
        travel_mm = abs(barrett.mm_from_counts(move.counts) - barrett.mm_from_counts(move.start_counts))
        return FingerMovePublic(from_counts=move.start_counts, to_counts=move.counts, travel_mm=round(travel_mm, 3),
                                velocity_counts_per_period=move.velocity, duration_s=round(move.duration_s, 3))


def _arm_move(move: CobraMove | None) -> ArmMovePublic | None:
    if move is None:
        return None
    return ArmMovePublic(
        from_mm=[round(v, 3) for v in move.start.as_tuple()[:3]], to_mm=[round(v, 3) for v in move.target.as_tuple()[:3]],
        distance_mm=round(move.distance_mm, 3), speed_mm_s=round(move.speed_mm_s, 3), accel_pct=round(move.accel_pct, 3),
        duration_s=round(move.duration_s, 3),
    )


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

