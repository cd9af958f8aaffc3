"""Validation of a trajectory against the rig and compilation into device commands.

``compile_plan`` checks every limit before anything is sent: Cobra reach, inner radius, Z stroke,
joint limits and joint speeds at points sampled along every line (``line_sample_step_m``), speed
and acceleration caps, Barrett targets inside [OT, CT] minus a margin, the Barrett velocity
range, F2 on the mechanism's line and its segments along the mechanism axis (a mechanism carried
by the arm moves with F1: its own travel is F2's less F1's), a strain limit (HSG) that is actually
set, the workcell (fingertip centres above the table by the clearance, the flange and both
fingertip centres out of every keep-out box, F1 and F2 at least the minimum separation apart, at
the same sampled points of every step), and F1/F2 synchrony: where both devices move in a step,
the finger's duration at the integer velocity it is sent and the arm's on its line agree within
the rig's tolerance; a finger that would have to go slower than its slowest velocity moves in
stages started on schedule (``BarrettMove.stages``) if they fit its serial exchange; otherwise the
plan is refused with the reason (never silently faster).

It collects every violation and raises ``TrajectoryValidationError`` naming step, point and
limit; otherwise it returns the ``ExecutionPlan`` in device units that the executor sends. The plan
starts with the arm at the rig's home and the finger at its home counts (the hand's
initialisation, HI, is the operator's action, not the plan's): the finger first moves to its start
counts with the arm still, then the arm approaches the trajectory's start along axis-aligned legs
(``[workcell] approach``), runs the trajectory's segments, and retracts: the finger releases to its
home counts with the arm still, then the arm retraces the approach in reverse to home.
``speed_scale`` (in (0, 1], e.g. 0.1 for a first run) scales every arm speed and every finger
velocity before the checks. ``ExecutionPlan.sha256`` binds it all to the trajectory, the speed
scale, the calibration, the device limits and the rig's identity: an approval names that hash,
and an execution recompiles the plan and refuses to start on any other.

``compile_retract`` plans the way home from wherever an aborted execution left the devices:
release first, then up to the transit height, across, and home, validated the same way and with
its own hash for the operator to confirm.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

import numpy as np

from hardware.adept.kinematics import CobraJoints, UnreachableError, inner_radius_mm, line_duration_s, solve_ik
from hardware.adept.simple_message import CobraPose
from hardware.calibration import RigCalibration, rotation_zyz
from hardware.errors import TrajectoryValidationError, Violation
from hardware.facts import BarrettFacts, DeviceFacts
from hardware.trajectory import Point3, Segment, Trajectory, canonical_number, canonical_sha256

SYNCHRONY = "F1/F2 synchrony"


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
    """The finger from ``start_counts`` to ``counts`` at ``velocity`` counts per control period.

    ``stages`` > 1: slower than the finger's slowest velocity can go, the move is sent as that many
    equal moves, the k-th (k = 0, 1, ...) started ``k * duration_s / stages`` after the step began;
    between two starts the finger is never more than one stage ahead of its planned position.
    ``duration_s`` is then the step's planned duration, not the finger's time in motion."""

    start_counts: int
    counts: int
    velocity: int
    duration_s: float
    stages: int = 1

    def stage_targets(self) -> tuple[int, ...]:
        """Counts at the end of each stage (the last is ``counts``)."""
        travel = self.counts - self.start_counts
        return tuple(self.start_counts + round(travel * (k + 1) / self.stages) for k in range(self.stages))

    @property
    def stage_period_s(self) -> float:
        return self.duration_s / self.stages


Phase = Literal["approach", "segment", "release", "return"]


def stage_exchange_s(barrett: BarrettFacts) -> float:
    """Serial time of one stage's exchange: ``<m>M n`` and ``<m>FGET P``, each with its echo and reply."""
    exchanged_bytes = 2 * (len("2M 17800\r") + len("2M 17800\n\r=> ")) + len("\n\r17800")
    bits_per_byte = 1 + barrett.bytesize + barrett.stopbits + (barrett.parity != "N")
    return exchanged_bytes * bits_per_byte / barrett.baud


def step_name(phase: Phase, part: str, index: int | None) -> str:
    return f"segment {index}" if phase == "segment" else f"{phase}: {part}"


@dataclass(frozen=True)
class PlannedSegment:
    """One step of the plan; both devices' moves of a step start together. ``None`` for a device
    that does not move in it. ``index`` is the trajectory's segment index (segments only);
    ``part`` names the step within its phase (``"finger to start"``, ``"rise"``, ``"translate"``,
    ``"descend"``, ``"open to home"``; empty for a trajectory segment)."""

    phase: Phase
    index: int | None
    start_point: int
    end_point: int
    cobra: CobraMove | None
    barrett: BarrettMove | None
    part: str = ""

    @property
    def name(self) -> str:
        """How violations and logs name the step: ``"approach: descend"``, ``"segment 3"``."""
        return step_name(self.phase, self.part, self.index)

    @property
    def duration_s(self) -> float:
        return max(self.cobra.duration_s if self.cobra else 0.0, self.barrett.duration_s if self.barrett else 0.0)


@dataclass(frozen=True)
class ExecutionPlan:
    """Everything the executor will send, in device units. It starts and ends with the arm at
    ``home_pose`` and the finger at ``home_counts``; every speed is already scaled by ``speed_scale``."""

    trajectory_sha256: str
    rig: str
    home_pose: CobraPose
    home_counts: int
    start_counts: int
    hsg: int
    speed_scale: float
    approach: tuple[PlannedSegment, ...]
    segments: tuple[PlannedSegment, ...]
    retract: tuple[PlannedSegment, ...]
    sha256: str
    calibration_sha256: str

    @property
    def steps(self) -> tuple[PlannedSegment, ...]:
        """Approach, segments, retract: every motion, in order."""
        return (*self.approach, *self.segments, *self.retract)

    @property
    def duration_s(self) -> float:
        return sum(step.duration_s for step in self.steps)


@dataclass(frozen=True)
class RetractPlan:
    """The way home from where the devices stopped: it starts with the arm at ``start_pose`` and the
    finger at ``start_counts`` (an execution must find them there) and ends at home."""

    rig: str
    start_pose: CobraPose
    start_counts: int
    home_pose: CobraPose
    home_counts: int
    hsg: int
    speed_scale: float
    steps: tuple[PlannedSegment, ...]
    sha256: str
    calibration_sha256: str

    @property
    def duration_s(self) -> float:
        return sum(step.duration_s for step in self.steps)


def _canonical_move(move: CobraMove | BarrettMove | None) -> dict[str, Any] | None:
    if move is None:
        return None
    values = asdict(move)
    return {
        k: ([_micro(x) for x in v.values()] if isinstance(v, dict) else (v if isinstance(v, int) else _micro(v))) for k, v in values.items()
    }


def _micro(value: float) -> str:
    return canonical_number(float(value), 6)


def _canonical_steps(steps: tuple[PlannedSegment, ...]) -> list[dict[str, Any]]:
    return [
        {
            "phase": s.phase,
            "part": s.part,
            "index": s.index,
            "start_point": s.start_point,
            "end_point": s.end_point,
            "cobra": _canonical_move(s.cobra),
            "barrett": _canonical_move(s.barrett),
        }
        for s in steps
    ]


def _document(
    kind: str,
    calibration: RigCalibration,
    facts: DeviceFacts,
    rig: str,
    steps: tuple[PlannedSegment, ...],
    hsg: int,
    speed_scale: float,
    **specific: Any,
) -> dict[str, Any]:
    return {
        "schema": 2,
        "kind": kind,
        "rig": rig,
        "hsg": hsg,
        "speed_scale": _micro(speed_scale),
        **specific,
        "steps": _canonical_steps(steps),
        "calibration": calibration.to_canonical_dict(),
        "device_limits": json.loads(json.dumps(asdict(facts), default=str)),
    }


def plan_document(
    trajectory: Trajectory,
    calibration: RigCalibration,
    facts: DeviceFacts,
    rig: str,
    steps: tuple[PlannedSegment, ...],
    hsg: int,
    speed_scale: float,
) -> dict[str, Any]:
    """The canonical document whose SHA-256 is the plan hash (µm, µs and micro-degree resolution)."""
    return _document("plan", calibration, facts, rig, steps, hsg, speed_scale, trajectory=trajectory.to_canonical_dict())


def retract_document(
    start_pose: CobraPose,
    start_counts: int,
    calibration: RigCalibration,
    facts: DeviceFacts,
    rig: str,
    steps: tuple[PlannedSegment, ...],
    hsg: int,
    speed_scale: float,
) -> dict[str, Any]:
    """The canonical document whose SHA-256 is the retract plan's hash."""
    start = {"pose": [_micro(v) for v in start_pose.as_tuple()], "counts": start_counts}
    return _document("retract", calibration, facts, rig, steps, hsg, speed_scale, start=start)


def flange_pose(point_scene_m: Point3, calibration: RigCalibration, facts: DeviceFacts) -> CobraPose:
    """The flange pose that puts the F1 fingertip centre at ``point_scene_m``."""
    cobra = calibration.cobra
    position_base_m = (cobra.T_base_scene @ np.array([*point_scene_m, 1.0]))[:3]
    R_base_flange = rotation_zyz(cobra.tool_yaw_deg, facts.adept.tool_pitch_deg, 0.0)
    flange_base_m = position_base_m - R_base_flange @ np.asarray(cobra.fingertip_flange_m)
    x, y, z = (float(v) * 1000.0 for v in flange_base_m)
    return CobraPose(x, y, z, cobra.tool_yaw_deg, facts.adept.tool_pitch_deg, 0.0)


def fingertips_base_mm(pose: CobraPose, counts: float, calibration: RigCalibration) -> tuple[np.ndarray, np.ndarray]:
    """F1's and F2's fingertip centres (base frame, mm) with the flange at ``pose`` and the finger
    at ``counts`` (F2 is on the mechanism's line, at the table's position for those counts)."""
    cobra, barrett = calibration.cobra, calibration.barrett
    R_base_flange = rotation_zyz(pose.yaw_deg, pose.pitch_deg, pose.roll_deg)
    f1_base_m = np.asarray(pose.as_tuple()[:3]) / 1000.0 + R_base_flange @ np.asarray(cobra.fingertip_flange_m)
    f1_scene_m = np.linalg.solve(cobra.T_base_scene, np.array([*f1_base_m, 1.0]))[:3]
    f2_scene_m = barrett.origin_at(f1_scene_m) + barrett.mm_from_counts(counts) / 1000.0 * np.asarray(barrett.axis_scene)
    f2_base_m = (cobra.T_base_scene @ np.array([*f2_scene_m, 1.0]))[:3]
    return f1_base_m * 1000.0, f2_base_m * 1000.0


def mechanism_mm(point_scene_m: Point3, calibration: RigCalibration, f1_scene_m: Point3 | None = None) -> float:
    """The mechanism position (mm) for F2 at ``point_scene_m``; a mechanism carried by the arm
    (``mount = "arm"``) moves with F1, which is then at ``f1_scene_m``."""
    if f1_scene_m is None and calibration.barrett.carried_by_arm:
        raise ValueError("the mechanism rides on the arm: F2's position on it depends on F1's (f1_scene_m)")
    return calibration.barrett.mechanism_mm(point_scene_m, f1_scene_m)


def _interpolate(start: CobraPose, end: CobraPose, fraction: float) -> CobraPose:
    x, y, z, yaw = (a + (b - a) * fraction for a, b in zip(start.as_tuple()[:4], end.as_tuple()[:4], strict=True))
    return CobraPose(x, y, z, yaw, start.pitch_deg, start.roll_deg)


def _xyz(point_mm: Any) -> str:
    return "({:.1f}, {:.1f}, {:.1f}) mm".format(*(float(v) for v in point_mm))


def check_cobra_line(
    start: CobraPose,
    end: CobraPose,
    speed_mm_s: float,
    calibration: RigCalibration,
    facts: DeviceFacts,
    point_index: int,
    segment_index: int | None,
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


def check_workcell(
    step_name: str,
    start: CobraPose,
    end: CobraPose,
    start_counts: float,
    end_counts: float,
    calibration: RigCalibration,
    point_index: int,
    segment_index: int | None,
) -> list[Violation]:
    """Table clearance, keep-out boxes and finger separation at points sampled along a step in which
    the flange goes from ``start`` to ``end`` and the finger from ``start_counts`` to ``end_counts``,
    both at the same fraction of their moves (the step's devices start together)."""
    workcell, barrett = calibration.workcell, calibration.barrett
    step_mm = calibration.limits.line_sample_step_m * 1000.0
    travel_mm = max(
        math.dist(start.as_tuple()[:3], end.as_tuple()[:3]), abs(barrett.mm_from_counts(end_counts) - barrett.mm_from_counts(start_counts))
    )
    samples = max(1, math.ceil(travel_mm / step_mm)) if travel_mm > 0 else 0
    lowest = workcell.lowest_fingertip_z_mm
    found: dict[tuple[str, str, str], Violation] = {}

    def flag(finger: str, limit: str, key: str, detail: str) -> None:
        found.setdefault((finger, limit, key), Violation(finger, point_index, segment_index, limit, f"{step_name}: {detail}"))

    for i in range(samples + 1):
        f = i / samples if samples else 0.0
        pose = _interpolate(start, end, f)
        f1, f2 = fingertips_base_mm(pose, start_counts + (end_counts - start_counts) * f, calibration)
        where = f", {100 * f:.0f}% along the step" if samples else ""
        points = (
            ("F1", "the flange", np.asarray(pose.as_tuple()[:3])),
            ("F1", "F1's fingertip centre", f1),
            ("F2", "F2's fingertip centre", f2),
        )
        for finger, label, point in points:
            if label != "the flange" and point[2] < lowest:
                flag(
                    finger,
                    "table clearance",
                    label,
                    f"{label} at {_xyz(point)}{where} is {point[2] - workcell.table_z_base_mm:.1f} mm above the table "
                    f"(z {workcell.table_z_base_mm:.1f} mm) < clearance {workcell.fingertip_clearance_mm:.1f} mm",
                )
            for box in workcell.keep_out:
                if box.contains(point):
                    flag(
                        finger,
                        "keep-out",
                        f"{label} {box.name}",
                        f"{label} at {_xyz(point)}{where} is inside keep-out box '{box.name}' {_xyz(box.min_mm)} to {_xyz(box.max_mm)}",
                    )
        separation = float(np.linalg.norm(f1 - f2))
        if separation < workcell.min_finger_separation_mm:
            flag(
                "F2",
                "finger separation",
                "",
                f"F1 and F2 fingertip centres {separation:.1f} mm apart at F1 {_xyz(f1)}, F2 {_xyz(f2)}{where} "
                f"< minimum {workcell.min_finger_separation_mm:.1f} mm",
            )
    return list(found.values())


def _check_speed_scale(speed_scale: float) -> None:
    if not (isinstance(speed_scale, (int, float)) and math.isfinite(speed_scale) and 0.0 < speed_scale <= 1.0):
        raise ValueError(f"speed_scale must be in (0, 1], not {speed_scale!r}")


def _same_xyz(a: CobraPose, b: CobraPose) -> bool:
    return a.as_tuple()[:3] == b.as_tuple()[:3]


def transit_waypoints(start: CobraPose, end: CobraPose, transit_z_mm: float) -> list[CobraPose]:
    """Axis-aligned legs from ``start`` to ``end``: vertically to ``transit_z_mm``, across at that
    height, vertically onto ``end``. A leg of zero length is dropped; the leg into a dropped corner
    takes over its yaw (``end``'s, turned on the crossing)."""
    corners = [replace(start, z_mm=transit_z_mm), replace(end, z_mm=transit_z_mm), end]
    kept = [start]
    for corner in corners:
        if not _same_xyz(corner, kept[-1]):
            kept.append(corner)
        elif len(kept) > 1:
            kept[-1] = corner
    return kept


def _leg_name(start: CobraPose, end: CobraPose) -> str:
    if (start.x_mm, start.y_mm) != (end.x_mm, end.y_mm):
        return "translate"
    return "rise" if end.z_mm > start.z_mm else "descend"


class _Planner:
    """Builds the validated steps of one plan and collects every violation they raise."""

    def __init__(self, calibration: RigCalibration, facts: DeviceFacts, speed_scale: float, accel_mm_s2: float) -> None:
        self.calibration = calibration
        self.facts = facts
        self.speed_scale = speed_scale
        self.accel_mm_s2 = accel_mm_s2
        self.accel_pct = 100.0 * accel_mm_s2 / facts.adept.accel_100pct_mm_s2
        self.violations: list[Violation] = []
        self.approach_speed_mm_s = calibration.limits.approach_speed_m_s * 1000.0 * speed_scale

    def check_accel(self, accel_m_s2: float) -> None:
        limits = self.calibration.limits
        if accel_m_s2 > limits.max_accel_m_s2:
            self.violations.append(
                Violation("F1", 0, None, "acceleration cap", f"{accel_m_s2:.3f} m/s^2 > {limits.max_accel_m_s2:.3f} m/s^2")
            )
        if self.accel_pct > 100.0:
            self.violations.append(Violation("F1", 0, None, "controller acceleration", f"ACCEL {self.accel_pct:.0f}% > 100%"))

    def check_hsg(self) -> None:
        hsg, disable = self.calibration.limits.hsg, self.facts.barrett.hsg_disable_min
        if not 0 <= hsg < disable:
            self.violations.append(
                Violation("F2", 0, None, "strain limit (HSG)", f"HSG {hsg} disables the strain stop (must be in [0, {disable - 1}])")
            )

    def counts_at(self, point: Point3, f1_point: Point3, point_index: int, segment_index: int | None) -> int:
        """The finger's counts for F2 at ``point`` (F1 at ``f1_point``), checked against the range,
        the mechanism's line and its calibration table."""
        limits, barrett = self.calibration.limits, self.calibration.barrett
        low, high = limits.barrett_open_counts + limits.barrett_margin_counts, limits.barrett_close_counts - limits.barrett_margin_counts
        mm = mechanism_mm(point, self.calibration, f1_point)
        counts = barrett.counts_from_mm(mm)
        if not low <= counts <= high:
            self.violations.append(
                Violation(
                    "F2",
                    point_index,
                    segment_index,
                    "Barrett range [OT, CT] minus margin",
                    f"target {counts:.0f} counts outside [{low}, {high}] (mechanism at {mm:.2f} mm)",
                )
            )
        off_line = barrett.off_line_m(point, f1_point)
        if off_line > limits.off_axis_tolerance_m:
            self.violations.append(
                Violation(
                    "F2",
                    point_index,
                    segment_index,
                    "F2 on the mechanism line",
                    f"F2 is {off_line * 1000:.3f} mm from the mechanism's line > {limits.off_axis_tolerance_m * 1000:.3f} mm",
                )
            )
        if not barrett.table_mm[0] <= mm <= barrett.table_mm[-1]:
            self.violations.append(
                Violation(
                    "F2",
                    point_index,
                    segment_index,
                    "mechanism calibration table",
                    f"mechanism at {mm:.2f} mm outside the table [{barrett.table_mm[0]}, {barrett.table_mm[-1]}] mm",
                )
            )
        return round(counts)

    def line(
        self, name: str, start: CobraPose, target: CobraPose, speed_mm_s: float, point_index: int, segment_index: int | None
    ) -> CobraMove | None:
        """The flange line, checked against the arm's limits; None when ``start`` and ``target`` coincide."""
        found = check_cobra_line(start, target, speed_mm_s, self.calibration, self.facts, point_index, segment_index)
        self.violations += [replace(v, detail=f"{name}: {v.detail}") for v in found]
        if _same_xyz(start, target):
            return None
        distance = math.dist(start.as_tuple()[:3], target.as_tuple()[:3])
        return CobraMove(start, target, speed_mm_s, self.accel_pct, line_duration_s(distance, speed_mm_s, self.accel_mm_s2))

    def finger(
        self, name: str, start_counts: int, counts: int, velocity: int, point_index: int, segment_index: int | None
    ) -> BarrettMove | None:
        barrett = self.facts.barrett
        if velocity > barrett.velocity_max:
            self.violations.append(
                Violation(
                    "F2",
                    point_index,
                    segment_index,
                    "Barrett velocity",
                    f"{name}: needs {velocity} counts/sample > MCV/MOV maximum {barrett.velocity_max}",
                )
            )
        if start_counts == counts:
            return None
        return BarrettMove(start_counts, counts, velocity, abs(counts - start_counts) * barrett.control_period_s / velocity)

    def step(
        self,
        phase: Phase,
        part: str,
        pose: CobraPose,
        target: CobraPose,
        speed_mm_s: float,
        start_counts: int,
        counts: int,
        velocity: int,
        *,
        index: int | None = None,
        start_point: int = 0,
        end_point: int = 0,
        point_index: int = 0,
    ) -> PlannedSegment:
        """One step, its lines checked and the workcell checked along it."""
        name = step_name(phase, part, index)
        cobra = self.line(name, pose, target, speed_mm_s, point_index, index)
        barrett = self.finger(name, start_counts, counts, velocity, point_index, index)
        self.violations += check_workcell(name, pose, target, start_counts, counts, self.calibration, point_index, index)
        return PlannedSegment(phase, index, start_point, end_point, cobra, barrett, part)

    def finger_step(
        self, phase: Phase, part: str, pose: CobraPose, start_counts: int, counts: int, point_index: int
    ) -> PlannedSegment | None:
        """The finger alone, the arm still, at the approach speed (scaled)."""
        if start_counts == counts:
            return None
        velocity = self._velocity_at_speed(start_counts, counts, self.approach_speed_mm_s)
        return self.step(
            phase,
            part,
            pose,
            pose,
            0.0,
            start_counts,
            counts,
            velocity,
            start_point=point_index,
            end_point=point_index,
            point_index=point_index,
        )

    def legs(
        self, phase: Phase, start: CobraPose, end: CobraPose, transit_z_mm: float, counts: int, point_index: int
    ) -> list[PlannedSegment]:
        """The arm alone along axis-aligned legs via ``transit_z_mm``, the finger holding ``counts``."""
        waypoints = transit_waypoints(start, end, transit_z_mm)
        if len(waypoints) == 1 and start.yaw_deg != end.yaw_deg:
            self.violations.append(
                Violation(
                    "F1",
                    point_index,
                    None,
                    "tool yaw",
                    f"{phase}: the tool would turn from {start.yaw_deg:.1f} deg to {end.yaw_deg:.1f} deg without moving; "
                    "set the rig's [home] yaw_deg to its tool_yaw_deg",
                )
            )
        return [
            self.step(
                phase,
                _leg_name(a, b),
                a,
                b,
                self.approach_speed_mm_s,
                counts,
                counts,
                self.facts.barrett.velocity_min,
                start_point=point_index,
                end_point=point_index,
                point_index=point_index,
            )
            for a, b in itertools.pairwise(waypoints)
        ]

    def _velocity_at_speed(self, start_counts: int, counts: int, speed_mm_s: float) -> int:
        """The finger's velocity (counts/sample) that moves the mechanism at ``speed_mm_s`` on average."""
        barrett, facts = self.calibration.barrett, self.facts.barrett
        travel_mm = abs(barrett.mm_from_counts(counts) - barrett.mm_from_counts(start_counts))
        if travel_mm == 0.0:
            return facts.velocity_min
        counts_per_s = abs(counts - start_counts) * speed_mm_s / travel_mm
        return max(facts.velocity_min, round(counts_per_s * facts.control_period_s))

    def segment(self, index: int, s1: Segment, s2: Segment, pose: CobraPose, counts: int) -> tuple[PlannedSegment, CobraPose, int]:
        """Trajectory segment ``index``: both devices together, the finger's velocity chosen so that it
        takes the arm's time (or F2's planned time when the arm is still), then checked for synchrony."""
        limits = self.calibration.limits
        for finger, seg in (("F1", s1), ("F2", s2)):
            speed = seg.speed_m_s * self.speed_scale
            if speed > limits.max_speed_m_s:
                self.violations.append(
                    Violation(finger, seg.end_point, index, "speed cap", f"{speed:.4f} m/s > {limits.max_speed_m_s:.4f} m/s")
                )
        self._check_mechanism_axis(index, s1, s2)
        target = flange_pose(s1.end_scene_m, self.calibration, self.facts) if s1.length_m > 0 else pose
        target_counts = self.counts_at(s2.end_scene_m, s1.end_scene_m, s2.end_point, index)
        speed_mm_s = s1.speed_m_s * 1000.0 * self.speed_scale
        arm_s = line_duration_s(math.dist(pose.as_tuple()[:3], target.as_tuple()[:3]), speed_mm_s, self.accel_mm_s2)
        planned_s = arm_s if arm_s > 0 else self._mechanism_duration_s(s1, s2)
        needed = abs(target_counts - counts) * self.facts.barrett.control_period_s / planned_s if planned_s > 0 else 0.0
        velocity = max(self.facts.barrett.velocity_min, round(needed))
        step = self.step(
            "segment",
            "",
            pose,
            target,
            speed_mm_s,
            counts,
            target_counts,
            velocity,
            index=index,
            start_point=s1.start_point,
            end_point=s1.end_point,
            point_index=s1.end_point,
        )
        if self._out_of_time(step) and needed < self.facts.barrett.velocity_min:
            step = self._staged(step, s2.end_point)
        else:
            self._check_synchrony(step, needed, s2.end_point)
        return step, target, target_counts

    def _out_of_time(self, step: PlannedSegment) -> bool:
        """Both devices move and the finger's duration misses the arm's by more than the tolerance."""
        if step.cobra is None or step.barrett is None:
            return False
        arm_s, finger_s = step.cobra.duration_s, step.barrett.duration_s
        return abs(arm_s - finger_s) > self.calibration.limits.sync_tolerance_for(max(arm_s, finger_s))

    def _staged(self, step: PlannedSegment, point_index: int) -> PlannedSegment:
        """The finger too slow for its slowest velocity: equal stages, each started on schedule, as
        many as keep it within the synchrony tolerance of its planned position (in time). Refused
        if a stage (its motion and its serial exchange) would not fit between two starts."""
        assert step.cobra is not None and step.barrett is not None
        move, barrett = step.barrett, self.facts.barrett
        planned_s = step.cobra.duration_s
        stages = max(1, math.ceil(planned_s / self.calibration.limits.sync_tolerance_for(planned_s)))
        staged = replace(move, duration_s=planned_s, stages=stages)
        travel = max(abs(b - a) for a, b in itertools.pairwise((move.start_counts, *staged.stage_targets())))
        busy_s = travel * barrett.control_period_s / move.velocity + stage_exchange_s(barrett)
        if busy_s > staged.stage_period_s:
            self.violations.append(
                Violation(
                    "F2",
                    point_index,
                    step.index,
                    SYNCHRONY,
                    f"{step.name}: the finger, slower than its slowest velocity {move.velocity} counts/sample, would move in "
                    f"{stages} stages {staged.stage_period_s:.3f} s apart, but a stage takes {busy_s:.3f} s "
                    f"(motion and serial exchange)",
                )
            )
        return replace(step, barrett=staged)

    def _mechanism_duration_s(self, s1: Segment, s2: Segment) -> float:
        """F2's planned time on the segment when the arm is still (so the mechanism's travel is F2's)."""
        speed = s2.speed_m_s * self.speed_scale
        return s2.length_m / speed if speed > 0 else 0.0

    def _check_mechanism_axis(self, index: int, s1: Segment, s2: Segment) -> None:
        barrett, limits = self.calibration.barrett, self.calibration.limits
        axis = np.asarray(barrett.axis_scene)
        displacement = barrett.mechanism_displacement_m(s2.start_scene_m, s2.end_scene_m, s1.start_scene_m, s1.end_scene_m)
        off_axis = float(np.linalg.norm(displacement - (displacement @ axis) * axis))
        if off_axis > limits.off_axis_tolerance_m:
            self.violations.append(
                Violation(
                    "F2",
                    s2.end_point,
                    index,
                    "F2 along mechanism axis",
                    f"off-axis component {off_axis * 1000:.3f} mm > {limits.off_axis_tolerance_m * 1000:.3f} mm",
                )
            )

    def _check_synchrony(self, step: PlannedSegment, needed: float, point_index: int) -> None:
        """Where both devices move, the finger at its integer velocity must take the arm's time."""
        if not self._out_of_time(step):
            return
        assert step.cobra is not None and step.barrett is not None
        arm_s, finger_s, velocity = step.cobra.duration_s, step.barrett.duration_s, step.barrett.velocity
        allowed = self.calibration.limits.sync_tolerance_for(max(arm_s, finger_s))
        barrett = self.facts.barrett
        faster = "the finger" if finger_s < arm_s else "the arm"
        if velocity == barrett.velocity_min and needed < velocity:
            why = (
                f"the finger's slowest velocity {velocity} counts/sample (MCV/MOV minimum) moves {velocity / needed:.0f}x "
                f"faster than planned ({needed:.2f} counts/sample)"
            )
        else:
            why = f"the finger's velocity is rounded to {velocity} counts/sample from {needed:.2f}"
        self.violations.append(
            Violation(
                "F2",
                point_index,
                step.index,
                SYNCHRONY,
                f"{step.name}: {faster} is faster: the finger takes {finger_s:.3f} s, the arm {arm_s:.3f} s, "
                f"more apart than the {allowed:.3f} s allowed: {why}",
            )
        )


def compile_plan(
    trajectory: Trajectory,
    calibration: RigCalibration,
    facts: DeviceFacts,
    rig: str | None = None,
    *,
    speed_scale: float = 1.0,
) -> ExecutionPlan:
    """Validate ``trajectory`` at ``speed_scale`` (in (0, 1]; ``ValueError`` otherwise); return its
    device plan or raise ``TrajectoryValidationError``.

    ``rig`` names the rig the plan is for (default: the calibration's name; the console passes
    the rig and its backend), so that a plan approved for one rig cannot run on another."""
    _check_speed_scale(speed_scale)
    planner = _Planner(calibration, facts, float(speed_scale), trajectory.accel_m_s2 * 1000.0)
    planner.check_accel(trajectory.accel_m_s2)
    planner.check_hsg()
    workcell = calibration.workcell
    home_pose, home_counts = calibration.home.arm_pose(facts), calibration.home.finger_counts
    start_pose = flange_pose(trajectory.f1.start_scene_m, calibration, facts)
    start_counts = planner.counts_at(trajectory.f2.start_scene_m, trajectory.f1.start_scene_m, 0, None)
    approach_z = workcell.safe_z_base_mm if workcell.approach == "translate-then-descend" else start_pose.z_mm
    opening = planner.finger_step("approach", "finger to start", home_pose, home_counts, start_counts, 0)
    approach = ([opening] if opening else []) + planner.legs("approach", home_pose, start_pose, approach_z, start_counts, 0)
    segments: list[PlannedSegment] = []
    pose, counts = start_pose, start_counts
    for index, (s1, s2) in enumerate(zip(trajectory.f1.segments, trajectory.f2.segments, strict=True)):
        step, pose, counts = planner.segment(index, s1, s2, pose, counts)
        segments.append(step)
    end_point = segments[-1].end_point if segments else 0
    return_z = workcell.safe_z_base_mm if workcell.approach == "translate-then-descend" else pose.z_mm
    release = planner.finger_step("release", "open to home", pose, counts, home_counts, end_point)
    retract = ([release] if release else []) + planner.legs("return", pose, home_pose, return_z, home_counts, end_point)
    if planner.violations:
        raise TrajectoryValidationError(planner.violations)
    rig = rig or calibration.name
    steps = (*approach, *segments, *retract)
    document = plan_document(trajectory, calibration, facts, rig, steps, calibration.limits.hsg, speed_scale)
    return ExecutionPlan(
        trajectory.sha256(),
        rig,
        home_pose,
        home_counts,
        start_counts,
        calibration.limits.hsg,
        float(speed_scale),
        tuple(approach),
        tuple(segments),
        tuple(retract),
        canonical_sha256(document),
        canonical_sha256(calibration.to_canonical_dict()),
    )


def compile_retract(
    arm_pose: CobraPose,
    finger_counts: int,
    calibration: RigCalibration,
    facts: DeviceFacts,
    rig: str | None = None,
    *,
    speed_scale: float = 1.0,
) -> RetractPlan:
    """The way home from where the devices stopped (after an abort): the finger opens to its home
    counts with the arm still (so the fingers no longer press on the object), then the arm rises
    vertically to the safe height (or stays at its own height if it is higher), translates above
    home and goes to home. Every line is checked against the arm's limits and the workcell;
    ``TrajectoryValidationError`` names every reason when no safe retract exists. Lines run at the
    rig's approach speed times ``speed_scale`` with its acceleration cap."""
    _check_speed_scale(speed_scale)
    limits = calibration.limits
    planner = _Planner(calibration, facts, float(speed_scale), limits.max_accel_m_s2 * 1000.0)
    planner.check_hsg()
    home_pose, home_counts = calibration.home.arm_pose(facts), calibration.home.finger_counts
    finger_counts = int(finger_counts)
    release = planner.finger_step("release", "open to home", arm_pose, finger_counts, home_counts, 0)
    transit_z = max(arm_pose.z_mm, calibration.workcell.safe_z_base_mm)
    steps = tuple(([release] if release else []) + planner.legs("return", arm_pose, home_pose, transit_z, home_counts, 0))
    if planner.violations:
        raise TrajectoryValidationError(planner.violations)
    rig = rig or calibration.name
    document = retract_document(arm_pose, finger_counts, calibration, facts, rig, steps, limits.hsg, speed_scale)
    return RetractPlan(
        rig,
        arm_pose,
        finger_counts,
        home_pose,
        home_counts,
        limits.hsg,
        float(speed_scale),
        steps,
        canonical_sha256(document),
        canonical_sha256(calibration.to_canonical_dict()),
    )
