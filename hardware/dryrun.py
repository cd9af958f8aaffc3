"""The dry run: read the rig without moving it, and the exact frames a plan's execution would send.

``read_rig`` makes read-only exchanges only (STATUS, CART_POSE, ``FGET P``/``OT``/``CT``) and says
in operator words what stands between the rig and an execution. ``planned_frames`` runs the plan
through the real drivers and executor against a fresh simulated rig (the emulators, in process)
started in the state just read, so its frames are the bytes the execution would write; the
emulators have no object between the fingers, so a strain stop on the real rig would end a
squeeze earlier than this shows.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

from hardware.adept.driver import readiness_problems
from hardware.adept.simple_message import CobraPose, RobotStatus
from hardware.backends import simulated_devices
from hardware.barrett.driver import FingerLimits
from hardware.calibration import RigCalibration
from hardware.devices import ArmDevice, FingerDevice
from hardware.errors import ExecutionAborted
from hardware.executor import Executor, ExecutorSettings
from hardware.facts import DeviceFacts
from hardware.plan import ExecutionPlan, check_cobra_line, check_workcell
from hardware.recorder import Direction, ExchangeRecord, Recorder
from hardware.replay import DeviceFrame, command_frames, render_frames
from hardware.simulated import SimulatedRig

log = logging.getLogger(__name__)

DRY_RUN_TIME_SCALE = 200.0
MODES = {1: "MANUAL", 2: "AUTO"}


def _mm(pose: CobraPose) -> str:
    return "({:.3f}, {:.3f}, {:.3f}) mm".format(*pose.as_tuple()[:3])


def _flag(value: int) -> str:
    return {1: "yes", 0: "no"}.get(value, "unknown")


@dataclass(frozen=True)
class RigReading:
    """What the rig reported: the controller's STATUS, the flange pose, the finger's counts and its
    OT/CT; ``problems`` bar an execution."""

    status: RobotStatus
    pose: CobraPose
    finger_counts: int
    finger_open_counts: int
    finger_close_counts: int
    problems: tuple[str, ...]

    @property
    def ready(self) -> bool:
        return not self.problems

    @property
    def brake_latched(self) -> bool:
        """Only the latch stands in the way, and an execution releases it before it moves."""
        return self.status.motion_possible == 0 and not readiness_problems(self.status, brake_latched_ok=True)

    def lines(self) -> list[str]:
        s = self.status
        lines = [
            (
                f"arm status: drives powered {_flag(s.drives_powered)}, e-stop {_flag(s.e_stopped)}, "
                f"error code {s.error_code}, in error {_flag(s.in_error)}, in motion {_flag(s.in_motion)}, "
                f"mode {MODES.get(s.mode, 'unknown')} ({s.mode}), motion possible {_flag(s.motion_possible)}"
            )
        ]
        if self.brake_latched:
            lines.append("arm brake latched (a stop, the watchdog or a disconnect): the execution resets it (BRAKE_RESET) first")
        p = self.pose
        lines.append(f"arm pose: {_mm(p)}, yaw {p.yaw_deg:.3f}, pitch {p.pitch_deg:.3f}, roll {p.roll_deg:.3f} deg")
        lines.append(f"finger: {self.finger_counts} counts, OT {self.finger_open_counts}, CT {self.finger_close_counts}")
        lines += [f"problem: {problem}" for problem in self.problems] or ["ready: no problem found"]
        return lines


def read_rig(
    arm: ArmDevice,
    finger: FingerDevice,
    calibration: RigCalibration,
    facts: DeviceFacts,
    *,
    home_pose: CobraPose | None = None,
) -> RigReading:
    """Read the rig with read-only exchanges only; never a motion command or a setting.

    ``home_pose`` is where the plan starts (default: the calibration's home)."""
    status = arm.status()
    pose = arm.pose()
    counts = finger.position_counts()
    limits = cast(FingerLimits, finger.read_limits())
    open_counts, close_counts = limits.open_counts, limits.close_counts
    home = home_pose or calibration.home.arm_pose(facts)
    # Every disconnect latches the controller's brake, so the latch alone bars nothing here.
    problems = [f"controller: {p}" for p in readiness_problems(status, brake_latched_ok=True)]
    problems += _home_problems(pose, counts, home, calibration)
    return RigReading(status, pose, counts, open_counts, close_counts, tuple(problems))


def _home_problems(pose: CobraPose, counts: int, home: CobraPose, calibration: RigCalibration) -> list[str]:
    limits = calibration.limits
    problems = []
    off_mm = math.dist(pose.as_tuple()[:3], home.as_tuple()[:3])
    if off_mm > limits.position_tolerance_m * 1000.0:
        problems.append(
            f"the arm is at {_mm(pose)}, {off_mm:.3f} mm from the plan's home {_mm(home)} "
            f"(tolerance {limits.position_tolerance_m * 1000.0:.3f} mm): bring it home with the teach pendant"
        )
    home_counts = calibration.home.finger_counts
    if abs(counts - home_counts) > limits.position_tolerance_counts:
        problems.append(
            f"the finger is at {counts} counts, {abs(counts - home_counts)} counts from its home {home_counts} "
            f"(tolerance {limits.position_tolerance_counts} counts)"
        )
    return problems


def plan_problems(plan: ExecutionPlan, reading: RigReading, calibration: RigCalibration, facts: DeviceFacts) -> list[str]:
    """What the plan needs of the rig as read: its first arm line driven from the actual pose (not
    only from home) within the Cobra's limits and the workcell, and every finger target inside the
    OT/CT the hand reported, minus the margin."""
    problems = []
    counts = reading.finger_counts
    for step in plan.steps:
        if step.cobra is None:
            counts = step.barrett.counts if step.barrett else counts
            continue
        line = step.cobra
        end_counts = step.barrett.counts if step.barrett else counts
        violations = check_cobra_line(reading.pose, line.target, line.speed_mm_s, calibration, facts, step.start_point, step.index)
        violations += check_workcell(
            f"{step.name} from the actual pose", reading.pose, line.target, counts, end_counts, calibration, step.start_point, step.index
        )
        problems += [f"{step.name} from the actual pose {_mm(reading.pose)}: {v.limit}: {v.detail}" for v in violations]
        break
    margin = calibration.limits.barrett_margin_counts
    low, high = sorted((reading.finger_open_counts, reading.finger_close_counts))
    outside = [s.barrett.counts for s in plan.steps if s.barrett and not low + margin <= s.barrett.counts <= high - margin]
    if outside:
        problems.append(f"finger targets {outside} counts outside the hand's [OT, CT] = [{low}, {high}] minus margin {margin}")
    return problems


@dataclass(frozen=True)
class DryRun:
    """The records of a plan's execution against emulators; ``failure`` if the executor refused or
    aborted (the frames then end where the execution would have stopped)."""

    plan_sha256: str
    records: tuple[ExchangeRecord, ...]
    facts: DeviceFacts
    failure: str | None = None

    def device_records(self, device: str, direction: Direction | None = None) -> tuple[ExchangeRecord, ...]:
        return tuple(r for r in self.records if r.device == device and (direction is None or r.direction == direction))

    def command_frames(self) -> tuple[DeviceFrame, ...]:
        """Every frame but the timing-dependent ones (heartbeat PINGs, STATUS reads, CART_POSE polls)."""
        return command_frames(self.records, self.facts)

    def sent(self) -> tuple[DeviceFrame, ...]:
        """The command frames written to the devices, in the order written."""
        return tuple(f for f in self.command_frames() if f.direction == "tx")

    def render(self, *, replies: bool = False) -> list[str]:
        """One line per command frame (device, meaning, hex); the replies too with ``replies``."""
        chosen: Sequence[DeviceFrame] = self.command_frames() if replies else self.sent()
        return render_frames(chosen, self.facts)


def planned_frames(
    plan: ExecutionPlan,
    calibration: RigCalibration,
    facts: DeviceFacts,
    *,
    arm_pose: CobraPose,
    finger_counts: int,
    time_scale: float = DRY_RUN_TIME_SCALE,
) -> DryRun:
    """Run ``plan`` through the real drivers and executor against a fresh simulated rig (the arm at
    ``arm_pose``, the finger initialised at ``finger_counts``), ``time_scale`` times faster."""
    recorder = Recorder()
    failure = None
    with (
        SimulatedRig(
            calibration, facts, hand_initialized=True, arm_pose=arm_pose, finger_counts=finger_counts, time_scale=time_scale
        ) as rig,
        simulated_devices(calibration, facts, recorder, rig=rig) as (arm, finger),
    ):
        try:
            Executor(arm, finger, calibration, facts, recorder, ExecutorSettings(time_scale=time_scale)).run(plan)
        except ExecutionAborted as exc:
            failure = str(exc)
            log.info("dry run of plan %s ended early: %s", plan.sha256, failure)
    return DryRun(plan.sha256, recorder.records(), facts, failure)
