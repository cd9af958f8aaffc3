"""The configured rig: calibration, device facts, the device backend, its hand's initialisation
record, trajectory validation, plans (at a chosen speed scale), rig readings and dry runs."""

from __future__ import annotations

from contextlib import AbstractContextManager
from dataclasses import dataclass, field

from app.server.hand_state import HandState
from app.server.schemas import (
    ArmMovePublic,
    DryRunPublic,
    FingerMotion,
    FingerMovePublic,
    FramePublic,
    PlanPublic,
    PlanStepPublic,
    RetractPublic,
    RigReadingPublic,
    RigStatusPublic,
    ValidationReport,
    ViolationPublic,
)
from app.server.settings import ServerSettings, SettingsError
from hardware.adept.simple_message import CobraPose
from hardware.backends import real_devices, simulated_devices
from hardware.calibration import RigCalibration, load_calibration
from hardware.devices import ArmDevice, FingerDevice
from hardware.dryrun import DryRun, RigReading, plan_problems, planned_frames, read_rig
from hardware.errors import ConfigurationError, TrajectoryValidationError
from hardware.facts import DeviceFacts, load_facts
from hardware.gate import MotionGate
from hardware.plan import (
    BarrettMove,
    CobraMove,
    ExecutionPlan,
    PlannedSegment,
    RetractPlan,
    compile_plan,
    compile_retract,
)
from hardware.recorder import Recorder
from hardware.replay import describe_frame
from hardware.simulated import SimulatedRig
from hardware.trajectory import Trajectory

DEVICE_OF_FINGER = {"F1": "Adept Cobra 600 (arm)", "F2": "Barrett BH8-262 finger (linear mechanism)"}
# Which rig files each backend accepts (RigCalibration.purpose). A real rig's file is refused by
# the simulated backend too: a console that looks like the real rig must be the real rig.
PURPOSES_OF_BACKEND = {"real": ("real",), "simulated": ("simulated", "test")}
HAND_STATE_FILE = "hand-state.json"


@dataclass(frozen=True)
class Rig:
    """``gate`` is the rig's motion gate: every device opened here writes through it. ``hand`` is
    the hand's initialisation record; ``simulated`` the simulated backend's emulators (arm pose,
    finger counts, hand initialised, brake latch), which outlive one execution like real devices."""

    settings: ServerSettings
    calibration: RigCalibration
    facts: DeviceFacts
    hand: HandState
    simulated: SimulatedRig | None = None
    gate: MotionGate = field(default_factory=MotionGate)

    @property
    def name(self) -> str:
        return self.calibration.name

    @property
    def purpose(self) -> str:
        return self.calibration.purpose

    @property
    def identity(self) -> str:
        """What a plan is bound to besides its calibration: the rig and how it is driven."""
        if self.settings.backend == "simulated":
            return f"{self.name} (simulated)"
        return f"{self.name} (real: Cobra at {self.settings.adept_host}, Barrett at {self.settings.barrett_port})"

    def devices(self, recorder: Recorder) -> AbstractContextManager[tuple[ArmDevice, FingerDevice]]:
        """Open both devices, writing through the rig's gate; closing them (every exit path) stops
        them. The hand is woken with a CR, never reset."""
        gate = self.gate
        if self.simulated is not None:
            return simulated_devices(self.calibration, self.facts, recorder, rig=self.simulated, gate=gate)
        assert self.settings.adept_host is not None and self.settings.barrett_port is not None
        return real_devices(
            self.calibration,
            self.facts,
            recorder,
            adept_host=self.settings.adept_host,
            barrett_port=self.settings.barrett_port,
            motion_port=self.settings.adept_motion_port,
            system_port=self.settings.adept_system_port,
            gate=gate,
        )

    def close(self) -> None:
        """At server shutdown, once every device session has ended: stop the simulated rig's emulators."""
        if self.simulated is not None:
            self.simulated.close()

    def stop_devices(self, recorder: Recorder) -> None:
        """Connect and send stop to both devices (start-up recovery, /stop with nothing running).
        The gate may be latched: opening the devices sends only queries, then the stops."""
        with self.devices(recorder) as (arm, finger):
            arm.stop()
            finger.stop()

    def plan(self, trajectory: Trajectory, speed_scale: float = 1.0) -> ExecutionPlan:
        """The device plan for this rig at ``speed_scale`` (0 < s <= 1), or ``TrajectoryValidationError``."""
        return compile_plan(trajectory, self.calibration, self.facts, rig=self.identity, speed_scale=speed_scale)

    def read(self, recorder: Recorder, home_pose: CobraPose | None = None) -> RigReading:
        """STATUS, pose, finger counts and OT/CT through the rig's devices, read-only."""
        with self.devices(recorder) as (arm, finger):
            return read_rig(arm, finger, self.calibration, self.facts, home_pose=home_pose)

    def retract_plan(self, reading: RigReading, speed_scale: float = 1.0) -> RetractPlan:
        """Release the finger and bring the arm home from where ``reading`` found the devices."""
        return compile_retract(
            reading.pose, reading.finger_counts, self.calibration, self.facts, rig=self.identity, speed_scale=speed_scale
        )

    def dry_run(self, plan: ExecutionPlan, reading: RigReading) -> DryRun:
        """The exact frames ``plan`` would send, run against emulators started in the state read."""
        return planned_frames(plan, self.calibration, self.facts, arm_pose=reading.pose, finger_counts=reading.finger_counts)

    def validate(self, trajectory: Trajectory) -> ValidationReport:
        fingers = {name: _motion(trajectory, name) for name in ("F1", "F2")}
        try:
            plan = self.plan(trajectory)
        except TrajectoryValidationError as error:
            violations = [ViolationPublic(**v.__dict__) for v in error.violations]
            return ValidationReport(
                valid=False, rig=self.name, violations=violations, segment_count=trajectory.segment_count, duration_s=None, fingers=fingers
            )
        duration_s = sum(segment.duration_s for segment in plan.segments)
        return ValidationReport(
            valid=True, rig=self.name, violations=[], segment_count=len(plan.segments), duration_s=round(duration_s, 3), fingers=fingers
        )

    def steps_public(self, steps: tuple[PlannedSegment, ...]) -> list[PlanStepPublic]:
        return [
            PlanStepPublic(
                phase=s.phase,
                part=s.part,
                segment_index=s.index,
                arm=_arm_move(s.cobra),
                finger=self._finger_move(s.barrett),
                duration_s=round(s.duration_s, 3),
            )
            for s in steps
        ]

    def plan_public(self, plan: ExecutionPlan) -> PlanPublic:
        steps = self.steps_public(plan.steps)
        return PlanPublic(
            sha256=plan.sha256,
            calibration_sha256=plan.calibration_sha256,
            trajectory_sha256=plan.trajectory_sha256,
            rig=plan.rig,
            speed_scale=plan.speed_scale,
            home_mm=[round(v, 3) for v in plan.home_pose.as_tuple()[:3]],
            hsg=plan.hsg,
            steps=steps,
            arm_travel_mm=_arm_travel(steps),
            finger_travel_mm=_finger_travel(steps),
            duration_s=round(plan.duration_s, 3),
        )

    def retract_public(self, plan: RetractPlan, reading: RigReading) -> RetractPublic:
        steps = self.steps_public(plan.steps)
        return RetractPublic(
            sha256=plan.sha256,
            rig=self.identity,
            speed_scale=plan.speed_scale,
            reading=reading_public(reading),
            home_mm=[round(v, 3) for v in plan.home_pose.as_tuple()[:3]],
            home_finger_counts=plan.home_counts,
            steps=steps,
            arm_travel_mm=_arm_travel(steps),
            finger_travel_mm=_finger_travel(steps),
            duration_s=round(plan.duration_s, 3),
        )

    def dry_run_public(self, plan: ExecutionPlan, reading: RigReading, dry_run: DryRun) -> DryRunPublic:
        frames = [
            FramePublic(device=f.device, index=f.index, meaning=describe_frame(f.device, f.direction, f.data, self.facts), hex=f.data.hex())
            for f in dry_run.sent()
        ]
        return DryRunPublic(
            plan_sha256=plan.sha256,
            speed_scale=plan.speed_scale,
            reading=reading_public(reading),
            plan_problems=plan_problems(plan, reading, self.calibration, self.facts),
            frames=frames,
            failure=dry_run.failure,
        )

    def _finger_move(self, move: BarrettMove | None) -> FingerMovePublic | None:
        if move is None:
            return None
        barrett = self.calibration.barrett
        travel_mm = abs(barrett.mm_from_counts(move.counts) - barrett.mm_from_counts(move.start_counts))
        return FingerMovePublic(
            from_counts=move.start_counts,
            to_counts=move.counts,
            travel_mm=round(travel_mm, 3),
            velocity_counts_per_period=move.velocity,
            duration_s=round(move.duration_s, 3),
            stages=move.stages,
        )


def reading_public(reading: RigReading) -> RigReadingPublic:
    status = RigStatusPublic(**reading.status.__dict__) if reading.status is not None else None
    pose = reading.pose
    return RigReadingPublic(
        status=status,
        pose_mm=[round(v, 3) for v in pose.as_tuple()[:3]],
        yaw_deg=round(pose.yaw_deg, 3),
        pitch_deg=round(pose.pitch_deg, 3),
        roll_deg=round(pose.roll_deg, 3),
        finger_counts=reading.finger_counts,
        finger_open_counts=reading.finger_open_counts,
        finger_close_counts=reading.finger_close_counts,
        problems=list(reading.problems),
        lines=reading.lines(),
    )


def _arm_travel(steps: list[PlanStepPublic]) -> float:
    return round(sum(s.arm.distance_mm for s in steps if s.arm), 3)


def _finger_travel(steps: list[PlanStepPublic]) -> float:
    return round(sum(s.finger.travel_mm for s in steps if s.finger), 3)


def _arm_move(move: CobraMove | None) -> ArmMovePublic | None:
    if move is None:
        return None
    return ArmMovePublic(
        from_mm=[round(v, 3) for v in move.start.as_tuple()[:3]],
        to_mm=[round(v, 3) for v in move.target.as_tuple()[:3]],
        distance_mm=round(move.distance_mm, 3),
        speed_mm_s=round(move.speed_mm_s, 3),
        accel_pct=round(move.accel_pct, 3),
        duration_s=round(move.duration_s, 3),
    )


def _motion(trajectory: Trajectory, name: str) -> FingerMotion:
    path = trajectory.finger(name)
    travel_m = sum(segment.length_m for segment in path.segments)
    speed_m_s = max((segment.speed_m_s for segment in path.segments), default=0.0)
    return FingerMotion(
        device=DEVICE_OF_FINGER[name],
        travel_mm=round(travel_m * 1000.0, 4),
        max_speed_mm_s=round(speed_m_s * 1000.0, 4),
        start_scene_m=[round(v, 9) for v in path.start_scene_m],
        end_scene_m=[round(v, 9) for v in path.end_scene_m],
    )


def load_checked_calibration(settings: ServerSettings) -> RigCalibration:
    """The rig file's calibration if the backend accepts its purpose; else ``SettingsError`` naming rig_file."""
    where = settings.rig_file or "the shipped simulated rig"
    try:
        calibration = load_calibration(settings.rig_file)
    except (ConfigurationError, OSError) as error:
        raise SettingsError(f"rig_file: {where}: {error}") from None
    accepted = PURPOSES_OF_BACKEND[settings.backend]
    if calibration.purpose not in accepted:
        hint = (
            'the real backend needs the measured rig\'s file (purpose = "real"), never a simulated or test rig'
            if settings.backend == "real"
            else "a real rig's file is for the real backend; use a simulated or test rig"
        )
        raise SettingsError(
            f"rig_file: {where} is rig '{calibration.name}' with purpose {calibration.purpose!r}; "
            f"the {settings.backend} backend accepts {' or '.join(repr(p) for p in accepted)}: {hint}"
        )
    return calibration


def load_rig(settings: ServerSettings) -> Rig:
    calibration = load_checked_calibration(settings)
    facts = load_facts()
    if settings.backend == "simulated":
        # The simulated hand powers up with the server: not initialised, and the record in memory.
        simulated = SimulatedRig(calibration, facts, hand_initialized=False, time_scale=settings.device_time_scale)
        return Rig(settings, calibration, facts, HandState(None), simulated.start())
    return Rig(settings, calibration, facts, HandState(settings.data_dir / HAND_STATE_FILE))
