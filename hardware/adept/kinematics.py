"""Cobra 600 SCARA inverse kinematics and the workspace checks shared by validation and emulator."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from hardware.facts import CobraLimits

Elbow = Literal["righty", "lefty"]


class UnreachableError(ValueError):
    """A flange pose outside the workspace; ``limit`` names the limit it violates."""

    def __init__(self, limit: str, detail: str) -> None:
        self.limit = limit
        self.detail = detail
        super().__init__(f"{limit}: {detail}")


@dataclass(frozen=True)
class CobraJoints:
    joint1_deg: float
    joint2_deg: float
    joint3_mm: float
    joint4_deg: float


def _in(value: float, bounds: tuple[float, float]) -> bool:
    return bounds[0] <= value <= bounds[1]


def inner_radius_mm(limits: CobraLimits) -> float:
    """Closest reachable radius: the elbow folded to its J2 limit."""
    q2 = math.radians(max(abs(limits.joint2_deg[0]), abs(limits.joint2_deg[1])))
    a1, a2 = limits.link1_mm, limits.link2_mm
    return math.sqrt(a1 * a1 + a2 * a2 + 2 * a1 * a2 * math.cos(q2))


def solve_ik(x_mm: float, y_mm: float, z_mm: float, yaw_deg: float, limits: CobraLimits, elbow: Elbow) -> CobraJoints:
    """Joint values for a flange pose (tool pointing down), or ``UnreachableError``.

    The joint-4 relation ``yaw = q1 + q2 + q4`` is the SCARA convention; its sign on the Cobra's
    V+ is listed as unconfirmed in docs/how-to/real-rig.md.
    """
    a1, a2 = limits.link1_mm, limits.link2_mm
    radius = math.hypot(x_mm, y_mm)
    if radius > a1 + a2:
        raise UnreachableError("reach", f"radius {radius:.1f} mm > reach {a1 + a2:.1f} mm")
    inner = inner_radius_mm(limits)
    if radius < inner:
        raise UnreachableError("inner radius", f"radius {radius:.1f} mm < inner radius {inner:.1f} mm")
    if not _in(z_mm, limits.z_mm):
        raise UnreachableError("Z stroke", f"z {z_mm:.1f} mm outside [{limits.z_mm[0]:.1f}, {limits.z_mm[1]:.1f}] mm")
    cos_q2 = max(-1.0, min(1.0, (radius * radius - a1 * a1 - a2 * a2) / (2 * a1 * a2)))
    q2 = math.acos(cos_q2) * (1.0 if elbow == "righty" else -1.0)
    q1 = math.atan2(y_mm, x_mm) - math.atan2(a2 * math.sin(q2), a1 + a2 * math.cos(q2))
    q1_deg, q2_deg = math.degrees(q1), math.degrees(q2)
    q1_deg = (q1_deg + 180.0) % 360.0 - 180.0
    if not _in(q1_deg, limits.joint1_deg):
        raise UnreachableError("joint 1", f"J1 {q1_deg:.1f} deg outside [{limits.joint1_deg[0]}, {limits.joint1_deg[1]}] deg")
    if not _in(q2_deg, limits.joint2_deg):
        raise UnreachableError("joint 2", f"J2 {q2_deg:.1f} deg outside [{limits.joint2_deg[0]}, {limits.joint2_deg[1]}] deg")
    q4_deg = yaw_deg - q1_deg - q2_deg
    if not _in(q4_deg, limits.joint4_deg):
        raise UnreachableError("joint 4", f"J4 {q4_deg:.1f} deg outside [{limits.joint4_deg[0]}, {limits.joint4_deg[1]}] deg")
    return CobraJoints(q1_deg, q2_deg, limits.z_mm[1] - z_mm, q4_deg)


def line_duration_s(distance_mm: float, speed_mm_s: float, accel_mm_s2: float) -> float:
    """Duration of a rest-to-rest trapezoidal straight move (triangular when too short to cruise)."""
    if distance_mm <= 0:
        return 0.0
    if distance_mm >= speed_mm_s * speed_mm_s / accel_mm_s2:
        return distance_mm / speed_mm_s + speed_mm_s / accel_mm_s2
    return 2.0 * math.sqrt(distance_mm / accel_mm_s2)


def line_progress_mm(elapsed_s: float, distance_mm: float, speed_mm_s: float, accel_mm_s2: float) -> float:
    """Distance travelled after ``elapsed_s`` along the profile of ``line_duration_s``."""
    total = line_duration_s(distance_mm, speed_mm_s, accel_mm_s2)
    if elapsed_s >= total:
        return distance_mm
    peak = min(speed_mm_s, math.sqrt(distance_mm * accel_mm_s2))
    ramp = peak / accel_mm_s2
    if elapsed_s < ramp:
        return 0.5 * accel_mm_s2 * elapsed_s * elapsed_s
    if elapsed_s < total - ramp:
        return 0.5 * accel_mm_s2 * ramp * ramp + peak * (elapsed_s - ramp)
    remaining = total - elapsed_s
    return distance_mm - 0.5 * accel_mm_s2 * remaining * remaining
