"""Validation of a trajectory against the rig and compilation into device commands.

``compile_plan`` checks every limit before anything is sent: Cobra reach, inner radius, Z stroke,
joint limits and joint speeds at points sampled along every line (``line_sample_step_m``), speed
and acceleration caps, Barrett targets inside [OT, CT] minus a margin, the Barrett velocity
range, F2 on the mechanism's line and its segments along the mechanism axis (a mechanism carried
by the arm moves with F1: its own travel is F2's less F1's), and a strain limit (HSG) that is actually set. It
collects every violation and raises ``TrajectoryValidationError`` naming point and limit;
otherwise it returns the ``ExecutionPlan`` in device units that the executor sends: the hand's
initialisation (HI) at home, the approach from the rig's home to the trajectory's start, the
trajectory's segments, and the retract (the finger opens to its home counts, then the arm goes
home). Everything that will move is in the plan, and ``ExecutionPlan.sha256`` binds it to the
trajectory, the calibration, the device limits and the rig's identity: an approval names that
hash, and an execution recompiles the plan and refuses to start on any other.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

from hardware.adept.kinematics import CobraJoints, UnreachableError, inner_radius_mm, line_duration_s, solve_ik
from hardware.adept.simple_message import CobraPose
from hardware.calibration import RigCalibration, rotation_zyz
from hardware.errors import TrajectoryValidationError, Violation
from hardware.facts import BarrettFacts, DeviceFacts
from hardware.trajectory import Point3, Trajectory, canonical_number, canonical_sha256


@dataclass(frozen=True)
class CobraMove:
    """A straight flange line from ``start`` to ``target`` (base frame, mm)."""

    start: CobraPose
    target: CobraPose
    speed_mm_s: float
    accel_pct: float
    duration_s: float

    @property
    def distance_mm(self) -> float:
        return math.dist(self.start.as_tuple()[:3], self.target.as_tuple()[:3])


@dataclass(frozen=True)
class BarrettMove:
    """The finger from ``start_counts`` to ``counts`` at ``velocity`` counts per control period."""

    start_counts: int
    counts: int
    velocity: int
    duration_s: float


Phase = Literal["approach", "segment", "release", "return"]


@dataclass(frozen=True)
class PlannedSegment:
    """One step of the plan; both devices' moves of a step start together. ``None`` for a device
    that does not move in it. ``index`` is the trajectory's segment index (segments only)."""

    phase: Phase
    index: int | None
    start_point: int
    end_point: int
    cobra: CobraMove | None
    barrett: BarrettMove | None

    @property
    def duration_s(self) -> float:
        return max(self.cobra.duration_s if self.cobra else 0.0, self.barrett.duration_s if self.barrett else 0.0)


@dataclass(frozen=True)
class ExecutionPlan:
    """Everything the executor will send, in device units. ``initialize_hand``: HI at home first."""

    trajectory_sha256: str
    rig: str
    home_pose: CobraPose
    initialized_counts: int
    start_counts: int
    hsg: int
    approach: PlannedSegment
    segments: tuple[PlannedSegment, ...]
    retract: tuple[PlannedSegment, ...]
    sha256: str
    calibration_sha256: str
    initialize_hand: bool = True

    @property
    def steps(self) -> tuple[PlannedSegment, ...]:
        """Approach, segments, retract: every motion after the hand's initialisation, in order."""
        return (self.approach, *self.segments, *self.retract)

    @property
    def duration_s(self) -> float:
        return sum(step.duration_s for step in self.steps)


def _canonical_move(move: CobraMove | BarrettMove | None) -> dict[str, Any] | None:
    if move is None:
        return None
    values = asdict(move)
    return {k: ([_micro(x) for x in v.values()] if isinstance(v, dict) else (v if isinstance(v, int) else _micro(v)))
            for k, v in values.items()}


def _micro(value: float) -> str:
    return canonical_number(float(value), 6)


def plan_document(
    trajectory: Trajectory, calibration: RigCalibration, facts: DeviceFacts, rig: str,
    initialize_hand: bool, steps: tuple[PlannedSegment, ...], hsg: int,
) -> dict[str, Any]:
    """The canonical document whose SHA-256 is the plan hash (µm, µs and micro-degree resolution)."""
    return {
        "schema": 1,
        "rig": rig,
        "initialize_hand": initialize_hand,
        "hsg": hsg,
        "steps": [{"phase": s.phase, "index": s.index, "start_point": s.start_point, "end_point": s.end_point,
                   "cobra": _canonical_move(s.cobra), "barrett": _canonical_move(s.barrett)} for s in steps],
        "trajectory": trajectory.to_canonical_dict(),
        "calibration": calibration.to_canonical_dict(),
        "device_limits": json.loads(json.dumps(asdict(facts), default=str)),
    }


def flange_pose(point_scene_m: Point3, calibration: RigCalibration, facts: DeviceFacts) -> CobraPose:
    """The flange pose that puts the F1 fingertip centre at ``point_scene_m``."""
    cobra = calibration.cobra
    position_base_m = (cobra.T_base_scene @ np.array([*point_scene_m, 1.0]))[:3]
    R_base_flange = rotation_zyz(cobra.tool_yaw_deg, facts.adept.tool_pitch_deg, 0.0)
    flange_base_m = position_base_m - R_base_flange @ np.asarray(cobra.fingertip_flange_m)
    x, y, z = (float(v) * 1000.0 for v in flange_base_m)
    return CobraPose(x, y, z, cobra.tool_yaw_deg, facts.adept.tool_pitch_deg, 0.0)


def mechanism_mm(point_scene_m: Point3, calibration: RigCalibration, f1_scene_m: Point3 | None = None) -> float:
    """The mechanism position (mm) for F2 at ``point_scene_m``; a mechanism carried by the arm
    (``mount = "arm"``) moves with F1, which is then at ``f1_scene_m``."""
    if f1_scene_m is None and calibration.barrett.carried_by_arm:
        raise ValueError("the mechanism rides on the arm: F2's position on it depends on F1's (f1_scene_m)")
    return calibration.barrett.mechanism_mm(point_scene_m, f1_scene_m)


def check_cobra_line(
    start: CobraPose, end: CobraPose, speed_mm_s: float, calibration: RigCalibration, facts: DeviceFacts,
    point_index: int, segment_index: int | None,
) -> list[Violation]:
    """Workspace, joint limits and joint speeds at points sampled along the flange line."""
    limits = facts.cobra
    margin_mm = calibration.limits.reach_margin_m * 1000.0
    z_margin_mm = calibration.limits.z_margin_m * 1000.0
    distance = math.dist(start.as_tuple()[:3], end.as_tuple()[:3])
    step_mm = calibration.limits.line_sample_step_m * 1000.0
    samples = max(1, math.ceil(distance / step_mm)) if distance > 0 else 0
    found: dict[str, Violation] = {}
    previous: CobraJoints | None = None

    def flag(limit: str, detail: str) -> None:
        found.setdefault(limit, Violation("F1", point_index, segment_index, limit, detail))

    for i in range(samples + 1):
        f = i / samples if samples else 0.0
        x, y, z = (a + (b - a) * f for a, b in zip(start.as_tuple()[:3], end.as_tuple()[:3], strict=True))
        where = f"flange ({x:.1f}, {y:.1f}, {z:.1f}) mm" + (f", {100 * f:.0f}% along the line" if samples else "")
        radius = math.hypot(x, y)
        if radius > limits.reach_mm - margin_mm:
            flag("reach", f"{where}: radius {radius:.1f} mm > reach {limits.reach_mm:.1f} mm - margin {margin_mm:.1f} mm")
        inner = inner_radius_mm(limits)
        if radius < inner + margin_mm:
            flag("inner radius", f"{where}: radius {radius:.1f} mm < inner radius {inner:.1f} mm + margin {margin_mm:.1f} mm")
        low, high = limits.z_mm[0] + z_margin_mm, limits.z_mm[1] - z_margin_mm
        if not low <= z <= high:
            flag("Z stroke", f"{where}: z {z:.1f} mm outside [{low:.1f}, {high:.1f}] mm (stroke minus margin)")
        try:
            joints = solve_ik(x, y, z, start.yaw_deg + (end.yaw_deg - start.yaw_deg) * f, limits, calibration.cobra.elbow)
        except UnreachableError as exc:
            flag(exc.limit, f"{where}: {exc.detail}")
            previous = None
            continue
        if previous is not None and speed_mm_s > 0:
            dt = (distance / samples) / speed_mm_s
            rates = (
                ("joint 1 speed", abs(joints.joint1_deg - previous.joint1_deg) / dt, limits.joint1_speed_deg_s, "deg/s"),
                ("joint 2 speed", abs(joints.joint2_deg - previous.joint2_deg) / dt, limits.joint2_speed_deg_s, "deg/s"),
                ("joint 3 speed", abs(joints.joint3_mm - previous.joint3_mm) / dt, limits.joint3_speed_mm_s, "mm/s"),
                ("joint 4 speed", abs(joints.joint4_deg - previous.joint4_deg) / dt, limits.joint4_speed_deg_s, "deg/s"),
            )
            for name, rate, cap, unit in rates:
                if rate > cap:
                    flag(name, f"{where}: {rate:.0f} {unit} > {cap:.0f} {unit}")
        previous = joints
    return list(found.values())


def compile_plan(trajectory: Trajectory, calibration: RigCalibration, facts: DeviceFacts, rig: str | None = None) -> ExecutionPlan:
    """Validate ``trajectory``; return its device plan or raise ``TrajectoryValidationError``.

    ``rig`` names the rig the plan is for (default: the calibration's name; the console passes
    the rig and its backend), so that a plan approved for one rig cannot run on another."""
    limits = calibration.limits
    barrett = facts.barrett
    violations: list[Violation] = []
    accel_mm_s2 = trajectory.accel_m_s2 * 1000.0
    accel_pct = 100.0 * accel_mm_s2 / facts.adept.accel_100pct_mm_s2
    if trajectory.accel_m_s2 > limits.max_accel_m_s2:
        violations.append(Violation("F1", 0, None, "acceleration cap", f"{trajectory.accel_m_s2:.3f} m/s^2 > {limits.max_accel_m_s2:.3f} m/s^2"))
    if accel_pct > 100.0:
        violations.append(Violation("F1", 0, None, "controller acceleration", f"ACCEL {accel_pct:.0f}% > 100%"))
    if not 0 <= limits.hsg < barrett.hsg_disable_min:
        violations.append(Violation("F2", 0, None, "strain limit (HSG)", f"HSG {limits.hsg} disables the strain stop (must be in [0, {barrett.hsg_disable_min - 1}])"))
    low_counts = limits.barrett_open_counts + limits.barrett_margin_counts
    high_counts = limits.barrett_close_counts - limits.barrett_margin_counts

    def counts_at(point: Point3, f1_point: Point3, point_index: int, segment_index: int | None) -> int:
        mm = mechanism_mm(point, calibration, f1_point)
        counts = calibration.barrett.counts_from_mm(mm)
        if not low_counts <= counts <= high_counts:
            violations.append(Violation(
                "F2", point_index, segment_index, "Barrett range [OT, CT] minus margin",
                f"target {counts:.0f} counts outside [{low_counts}, {high_counts}] "
                f"(mechanism at {mm:.2f} mm)",
            ))
        off_line = calibration.barrett.off_line_m(point, f1_point)
        if off_line > limits.off_axis_tolerance_m:
            violations.append(Violation(
                "F2", point_index, segment_index, "F2 on the mechanism line",
                f"F2 is {off_line * 1000:.3f} mm from the mechanism's line > {limits.off_axis_tolerance_m * 1000:.3f} mm",
            ))
        if not calibration.barrett.table_mm[0] <= mm <= calibration.barrett.table_mm[-1]:
            violations.append(Violation(
                "F2", point_index, segment_index, "mechanism calibration table",
                f"mechanism at {mm:.2f} mm outside the table [{calibration.barrett.table_mm[0]}, {calibration.barrett.table_mm[-1]}] mm",
            ))
        return round(counts)

    start_pose = flange_pose(trajectory.f1.start_scene_m, calibration, facts)
    start_counts = counts_at(trajectory.f2.start_scene_m, trajectory.f1.start_scene_m, 0, None)
    home_pose = calibration.home.arm_pose(facts)
    home_counts = calibration.home.finger_counts
    initialized_counts = limits.barrett_open_counts
    approach_speed_mm_s = limits.approach_speed_m_s * 1000.0
    approach = PlannedSegment(
        "approach", None, 0, 0,
        _line(home_pose, start_pose, approach_speed_mm_s, accel_pct, accel_mm_s2, calibration, facts, violations, 0, None),
        _finger_line(initialized_counts, start_counts, barrett.velocity_min, barrett),
    )
    axis = np.asarray(calibration.barrett.axis_scene)
    segments: list[PlannedSegment] = []
    pose = start_pose
    counts = start_counts
    for index, (s1, s2) in enumerate(zip(trajectory.f1.segments, trajectory.f2.segments, strict=True)):
        for finger, seg in (("F1", s1), ("F2", s2)):
            if seg.speed_m_s > limits.max_speed_m_s:
                violations.append(Violation(finger, seg.end_point, index, "speed cap", f"{seg.speed_m_s:.4f} m/s > {limits.max_speed_m_s:.4f} m/s"))
        cobra_move = None
        target = flange_pose(s1.end_scene_m, calibration, facts)
        if s1.length_m > 0:
            cobra_move = _line(pose, target, s1.speed_m_s * 1000.0, accel_pct, accel_mm_s2, calibration, facts,
                               violations, s1.end_point, index)
        pose = target
        displacement = calibration.barrett.mechanism_displacement_m(s2.start_scene_m, s2.end_scene_m, s1.start_scene_m, s1.end_scene_m)
        off_axis = float(np.linalg.norm(displacement - (displacement @ axis) * axis))
        if off_axis > limits.off_axis_tolerance_m:
            violations.append(Violation(
                "F2", s2.end_point, index, "F2 along mechanism axis",
                f"off-axis component {off_axis * 1000:.3f} mm > {limits.off_axis_tolerance_m * 1000:.3f} mm",
            ))
        target_counts = counts_at(s2.end_scene_m, s1.end_scene_m, s2.end_point, index)
        barrett_move = None
        if target_counts != counts:
            start_mm = mechanism_mm(s2.start_scene_m, calibration, s1.start_scene_m)
            end_mm = mechanism_mm(s2.end_scene_m, calibration, s1.end_scene_m)
            mechanism_speed_m_s = s2.speed_m_s
            durations = [s.length_m / s.speed_m_s for s in (s1, s2) if s.speed_m_s > 0]
            if calibration.barrett.carried_by_arm and durations:  # its own travel, in the segment's duration
                mechanism_speed_m_s = abs(end_mm - start_mm) / 1000.0 / max(durations)
            counts_per_s = mechanism_speed_m_s * 1000.0 * calibration.barrett.counts_per_mm_max(start_mm, end_mm)
            velocity = max(barrett.velocity_min, math.ceil(counts_per_s * barrett.control_period_s))
            if velocity > barrett.velocity_max:
                violations.append(Violation(
                    "F2", s2.end_point, index, "Barrett velocity",
                    f"needs {velocity} counts/sample > MCV/MOV maximum {barrett.velocity_max}",
                ))
            barrett_move = _finger_line(counts, target_counts, velocity, barrett)
        counts = target_counts
        segments.append(PlannedSegment("segment", index, s1.start_point, s1.end_point, cobra_move, barrett_move))
    end_point = segments[-1].end_point if segments else 0
    retract = tuple(step for step in (
        PlannedSegment("release", None, end_point, end_point, None, _finger_line(counts, home_counts, barrett.velocity_min, barrett)),
        PlannedSegment("return", None, end_point, end_point,
                       _line(pose, home_pose, approach_speed_mm_s, accel_pct, accel_mm_s2, calibration, facts, violations, end_point, None),
                       None),
    ) if step.cobra is not None or step.barrett is not None)
    if violations:
        raise TrajectoryValidationError(violations)
    rig = rig or calibration.name
    steps = (approach, *segments, *retract)
    document = plan_document(trajectory, calibration, facts, rig, True, steps, limits.hsg)
    return ExecutionPlan(
        trajectory.sha256(), rig, home_pose, initialized_counts, start_counts, limits.hsg, approach,
        tuple(segments), retract, canonical_sha256(document), canonical_sha256(calibration.to_canonical_dict()),
    )


def _line(
    start: CobraPose, target: CobraPose, speed_mm_s: float, accel_pct: float, accel_mm_s2: float,
    calibration: RigCalibration, facts: DeviceFacts, violations: list[Violation], point_index: int, segment_index: int | None,
) -> CobraMove | None:
    """The validated flange line, or None when ``start`` and ``target`` coincide."""
    distance = math.dist(start.as_tuple()[:3], target.as_tuple()[:3])
    violations += check_cobra_line(start, target, speed_mm_s, calibration, facts, point_index, segment_index)
    if distance == 0.0:
        return None
    return CobraMove(start, target, speed_mm_s, accel_pct, line_duration_s(distance, speed_mm_s, accel_mm_s2))


def _finger_line(start_counts: int, counts: int, velocity: int, barrett: BarrettFacts) -> BarrettMove | None:
    if start_counts == counts:
        return None
    return BarrettMove(start_counts, counts, velocity, abs(counts - start_counts) / (velocity / barrett.control_period_s))
