"""Device-independent fingertip trajectory: straight-line translations in the scene frame.

Built from a solver result (``schema`` 1): ``trajectories`` maps ``F1``, ``F2``, ``A`` to lists of
fingertip-centre points (metres, scene frame, ``[x, y]`` or ``[x, y, z]``; first = start) aligned
with ``frames``. F1 (carried by the Cobra) and F2 (pushed by the Barrett finger) become
segments; the adversary A is not driven.

Segment ``i`` of both fingers runs together. Both fingers take the same duration on it: the
finger with the longer translation moves at ``speed_m_s``, the other proportionally slower.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from hardware.errors import TrajectoryFormatError

Mode = Literal["per_interval", "straightened"]
DRIVEN_FINGERS = ("F1", "F2")
Point3 = tuple[float, float, float]

# Below these a move takes days, and the shorter finger's proportional speed can underflow to zero
# (a zero-speed move of non-zero length has no duration).
MIN_SPEED_M_S = 1e-5
MIN_ACCEL_M_S2 = 1e-3


@dataclass(frozen=True)
class Segment:
    """A straight translation from ``start_scene_m`` to ``end_scene_m`` at ``speed_m_s``.

    ``start_point``/``end_point`` index the solver's points, so errors can name them.
    """

    start_scene_m: Point3
    end_scene_m: Point3
    speed_m_s: float
    start_point: int
    end_point: int

    @property
    def length_m(self) -> float:
        return math.dist(self.start_scene_m, self.end_scene_m)


@dataclass(frozen=True)
class FingerPath:
    finger: str
    start_scene_m: Point3
    segments: tuple[Segment, ...]

    @property
    def end_scene_m(self) -> Point3:
        return self.segments[-1].end_scene_m if self.segments else self.start_scene_m


@dataclass(frozen=True)
class Trajectory:
    mode: Mode
    speed_m_s: float
    accel_m_s2: float
    f1: FingerPath
    f2: FingerPath
    parameters: tuple[float, ...]

    @property
    def segment_count(self) -> int:
        return len(self.f1.segments)

    def finger(self, name: str) -> FingerPath:
        return {"F1": self.f1, "F2": self.f2}[name]

    @classmethod
    def from_result(
        cls, result: Mapping[str, Any], mode: Mode = "per_interval", *, speed_m_s: float, accel_m_s2: float = 0.5
    ) -> Trajectory:
        if result.get("schema") != 1:
            raise TrajectoryFormatError(f"solver result schema {result.get('schema')!r} is not 1")
        if mode not in ("per_interval", "straightened"):
            raise TrajectoryFormatError(f"mode must be 'per_interval' or 'straightened', not {mode!r}")
        if not (math.isfinite(speed_m_s) and speed_m_s >= MIN_SPEED_M_S and math.isfinite(accel_m_s2) and accel_m_s2 >= MIN_ACCEL_M_S2):
            raise TrajectoryFormatError(f"speed {speed_m_s} m/s and accel {accel_m_s2} m/s^2 must be at least "
                                        f"{MIN_SPEED_M_S} m/s and {MIN_ACCEL_M_S2} m/s^2")
        trajectories = result.get("trajectories")
        if not isinstance(trajectories, Mapping):
            raise TrajectoryFormatError("solver result has no 'trajectories' mapping")
        points = {name: _points(trajectories, name) for name in DRIVEN_FINGERS}
        count = len(points["F1"])
        if len(points["F2"]) != count:
            raise TrajectoryFormatError(f"F1 has {count} points, F2 has {len(points['F2'])}")
        frames = result.get("frames", [])
        if len(frames) != count:
            raise TrajectoryFormatError(f"{len(frames)} frames for {count} trajectory points")
        parameters = tuple(float(frame.get("parameter", math.nan)) for frame in frames)
        pairs = [(i, i + 1) for i in range(count - 1)] if mode == "per_interval" else [(0, count - 1)]
        if count == 1:
            pairs = []
        segments: dict[str, list[Segment]] = {name: [] for name in DRIVEN_FINGERS}
        for a, b in pairs:
            lengths = {n: math.dist(points[n][a], points[n][b]) for n in DRIVEN_FINGERS}
            longest = max(lengths.values())
            for name in DRIVEN_FINGERS:
                speed = speed_m_s * lengths[name] / longest if longest > 0 else 0.0
                segments[name].append(Segment(points[name][a], points[name][b], speed, a, b))
        return cls(
            mode=mode,
            speed_m_s=float(speed_m_s),
            accel_m_s2=float(accel_m_s2),
            f1=FingerPath("F1", points["F1"][0], tuple(segments["F1"])),
            f2=FingerPath("F2", points["F2"][0], tuple(segments["F2"])),
            parameters=parameters,
        )

    def to_canonical_dict(self) -> dict[str, Any]:
        def path(p: FingerPath) -> dict[str, Any]:
            return {
                "start_scene_m": [_fmt(v) for v in p.start_scene_m],
                "segments": [
                    {
                        "start_point": s.start_point,
                        "end_point": s.end_point,
                        "end_scene_m": [_fmt(v) for v in s.end_scene_m],
                        "speed_m_s": _fmt(s.speed_m_s),
                    }
                    for s in p.segments
                ],
            }

        return {
            "schema": 1,
            "mode": self.mode,
            "speed_m_s": _fmt(self.speed_m_s),
            "accel_m_s2": _fmt(self.accel_m_s2),
            "parameters": [_fmt(v) for v in self.parameters],
            "fingers": {"F1": path(self.f1), "F2": path(self.f2)},
        }

    def to_canonical_json(self) -> str:
        """Sorted keys, no whitespace, floats as strings with 9 decimals (nanometre resolution)."""
        return json.dumps(self.to_canonical_dict(), sort_keys=True, separators=(",", ":"))

    def sha256(self) -> str:
        return hashlib.sha256(self.to_canonical_json().encode("utf-8")).hexdigest()


def _fmt(value: float) -> str:
    if not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    text = f"{value:.9f}"
    return "0.000000000" if text == "-0.000000000" else text


def _points(trajectories: Mapping[str, Any], name: str) -> list[Point3]:
    raw = trajectories.get(name)
    if not isinstance(raw, Sequence) or not raw:
        raise TrajectoryFormatError(f"trajectory {name} is missing or empty")
    points: list[Point3] = []
    for index, point in enumerate(raw):
        if not isinstance(point, Sequence) or len(point) not in (2, 3):
            raise TrajectoryFormatError(f"{name} point {index} is {point!r}, not [x, y] or [x, y, z]")
        values = tuple(float(v) for v in point) + ((0.0,) if len(point) == 2 else ())
        if not all(math.isfinite(v) for v in values):
            raise TrajectoryFormatError(f"{name} point {index} is not finite: {point!r}")
        points.append((values[0], values[1], values[2]))
    return points
