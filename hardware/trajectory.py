"""Device-independent fingertip trajectory: straight-line translations in the scene frame.

Built from `FingertipPaths`: F1's and F2's fingertip-centre points (metres, scene frame, ``[x, y]`` or
``[x, y, z]``; first = start), one per frame of a solver result in which both appear — every frame of a
2D result; for a 3D pickup every frame but the rest phase's (the fingers are placed on the rested solid,
so those frames have no fingertip). The result models give them (``app.results``:
``result.fingertip_paths()``). F1 (carried by the Cobra) and F2 (pushed by the Barrett finger) become
segments; the adversary A is not driven. A segment's ``start_point``/``end_point`` are indices of the
result's frames.

Segment ``i`` of both fingers runs together. Both fingers take the same duration on it: the
finger with the longer translation moves at ``speed_m_s``, the other proportionally slower.

2D results: ``per_interval`` is one segment per frame interval (Algorithm 1 turns the fingers at
every event), ``straightened`` one from the first point to the last. 3D pickups (Algorithm 2): the
fingers translate at constant velocity within a phase, ρ(d̂₁, s·d̂₂) in the squeeze and (0, 0, 1)
per unit height in the lift and the carry, while the frames are the object's contact events
(hundreds in the lift, most of them under a micrometre apart). ``per_interval`` therefore joins
consecutive intervals as long as one straight segment per finger, run synchronously, passes
through both fingers' positions at every frame in between (within ``STRAIGHT_TOLERANCE_M``; a
repeated frame at a phase boundary is joined the same way): the squeeze and the lift, lossless.
``straightened`` connects the start and the end of each motion phase (squeeze; lift with the
carry) — one line from the squeeze's start to the lift's end would lift the object before the lift
test holds.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from hardware.errors import TrajectoryFormatError

Mode = Literal["per_interval", "straightened"]
Motion = Literal["planar", "pickup"]
DRIVEN_FINGERS = ("F1", "F2")
Point3 = tuple[float, float, float]

# Below these a move takes days, and the shorter finger's proportional speed can underflow to zero
# (a zero-speed move of non-zero length has no duration).
MIN_SPEED_M_S = 1e-5
MIN_ACCEL_M_S2 = 1e-3
# A pickup's intervals are joined while every frame in between stays this close to the joined
# segments: the canonical form's resolution, far below the Cobra's repeatability (10-20 um).
STRAIGHT_TOLERANCE_M = 1e-9
# A pickup's motion phases for ``straightened``: the carry continues the lift at the same velocity.
PICKUP_MOTION_PHASES = {"squeeze": "squeeze", "lift": "lift", "carry": "lift"}


@dataclass(frozen=True, eq=False)
class FingertipPaths:
    """What a trajectory is made from: the driven fingertips' centres at the frames of a solver result in
    which both appear, and every frame's parameter. Refused with ``TrajectoryFormatError`` naming what is
    wrong unless consistent.

    Attributes:
        f1_m: (k, 2) or (k, 3) F1's tip centre at each point, metres, scene frame (a 2D result's points
            lie in z = 0 and may omit it), k ≥ 1.
        f2_m: (k, 2) or (k, 3) F2's at the same points.
        frames: (k,) increasing indices of the result frames the points are at.
        phases: (k,) the phase of each point's frame ("squeeze", "lift", ...).
        parameters: (m,) the parameter of every frame of the result, m > frames[-1] (a pickup's rest
            frames have no fingertips); part of the trajectory's canonical form.
        motion: "planar" (2D: the fingers turn at every event, Algorithm 1) or "pickup" (3D: they translate
            at constant velocity within a phase, Algorithm 2).
    """

    f1_m: np.ndarray
    f2_m: np.ndarray
    frames: tuple[int, ...]
    phases: tuple[str, ...]
    parameters: tuple[float, ...]
    motion: Motion

    def __post_init__(self) -> None:
        count = None
        for name in DRIVEN_FINGERS:
            points = np.asarray(self.finger_m(name), dtype=float)
            if points.ndim != 2 or len(points) == 0 or points.shape[1] not in (2, 3):
                raise TrajectoryFormatError(f"{name} points have shape {points.shape}, not (k, 2) or (k, 3) with k >= 1")
            bad = np.flatnonzero(~np.isfinite(points).all(axis=1))
            if len(bad):
                raise TrajectoryFormatError(f"{name} point {bad[0]} is not finite: {points[bad[0]].tolist()!r}")
            if count is not None and len(points) != count:
                raise TrajectoryFormatError(f"F1 has {count} points, F2 has {len(points)}")
            count = len(points)
        if len(self.frames) != count or len(self.phases) != count:
            raise TrajectoryFormatError(f"{len(self.frames)} frames and {len(self.phases)} phases for {count} trajectory points")
        if any(b <= a for a, b in zip(self.frames, self.frames[1:])) or self.frames[0] < 0 or self.frames[-1] >= len(self.parameters):
            raise TrajectoryFormatError(f"the points' frames are not increasing indices into the {len(self.parameters)} frames")
        if self.motion not in ("planar", "pickup"):
            raise TrajectoryFormatError(f"motion must be 'planar' or 'pickup', not {self.motion!r}")

    def finger_m(self, name: str) -> np.ndarray:
        """(k, 2) or (k, 3) tip centres of driven finger `name` ("F1" or "F2")."""
        return {"F1": self.f1_m, "F2": self.f2_m}[name]

    @classmethod
    def from_frames(cls, frames: Sequence[tuple[str, float, Mapping[str, Sequence[float]]]], motion: Motion) -> FingertipPaths:
        """The paths through a result's frames, given as (phase, parameter, tip centre of each body present):
        the points are the frames in which both F1 and F2 appear; a frame with only one of them is refused."""
        points: dict[str, list[Sequence[float]]] = {name: [] for name in DRIVEN_FINGERS}
        indices, phases = [], []
        for index, (phase, _, bodies) in enumerate(frames):
            present = [name for name in DRIVEN_FINGERS if name in bodies]
            if len(present) == len(DRIVEN_FINGERS):
                indices.append(index)
                phases.append(phase)
                for name in DRIVEN_FINGERS:
                    points[name].append(bodies[name])
            elif present:
                raise TrajectoryFormatError(f"frame {index} has {present[0]} but not the other driven finger")
        if not indices:
            raise TrajectoryFormatError(f"none of the {len(frames)} frames has both F1 and F2")
        return cls(
            f1_m=np.array(points["F1"], dtype=float),
            f2_m=np.array(points["F2"], dtype=float),
            frames=tuple(indices),
            phases=tuple(phases),
            parameters=tuple(float(parameter) for _, parameter, _ in frames),
            motion=motion,
        )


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
    def from_paths(cls, paths: FingertipPaths, mode: Mode = "per_interval", *, speed_m_s: float, accel_m_s2: float = 0.5) -> Trajectory:
        """The trajectory along `paths` in `mode`, the faster finger at `speed_m_s` (m/s) on each segment,
        accelerating at `accel_m_s2` (m/s²)."""
        if mode not in ("per_interval", "straightened"):
            raise TrajectoryFormatError(f"mode must be 'per_interval' or 'straightened', not {mode!r}")
        if not (math.isfinite(speed_m_s) and speed_m_s >= MIN_SPEED_M_S and math.isfinite(accel_m_s2) and accel_m_s2 >= MIN_ACCEL_M_S2):
            raise TrajectoryFormatError(
                f"speed {speed_m_s} m/s and accel {accel_m_s2} m/s^2 must be at least {MIN_SPEED_M_S} m/s and {MIN_ACCEL_M_S2} m/s^2"
            )
        points = {name: _points(paths.finger_m(name)) for name in DRIVEN_FINGERS}
        count = len(points["F1"])
        if paths.motion == "pickup":
            pairs = _pickup_pairs(points, paths.phases, mode)
        else:
            pairs = [(i, i + 1) for i in range(count - 1)] if mode == "per_interval" else [(0, count - 1)]
            if count == 1:
                pairs = []
        segments: dict[str, list[Segment]] = {name: [] for name in DRIVEN_FINGERS}
        for a, b in pairs:
            lengths = {n: math.dist(points[n][a], points[n][b]) for n in DRIVEN_FINGERS}
            longest = max(lengths.values())
            for name in DRIVEN_FINGERS:
                # speed × (length / longest): the longer finger gets speed_m_s exactly ((speed × L) / L need not be speed).
                speed = speed_m_s * (lengths[name] / longest) if longest > 0 else 0.0
                segments[name].append(Segment(points[name][a], points[name][b], speed, paths.frames[a], paths.frames[b]))
        return cls(
            mode=mode,
            speed_m_s=float(speed_m_s),
            accel_m_s2=float(accel_m_s2),
            f1=FingerPath("F1", points["F1"][0], tuple(segments["F1"])),
            f2=FingerPath("F2", points["F2"][0], tuple(segments["F2"])),
            parameters=paths.parameters,
        )

    def to_canonical_dict(self) -> dict[str, Any]:
        def path(p: FingerPath) -> dict[str, Any]:
            return {
                "start_scene_m": [canonical_number(v) for v in p.start_scene_m],
                "segments": [
                    {
                        "start_point": s.start_point,
                        "end_point": s.end_point,
                        "end_scene_m": [canonical_number(v) for v in s.end_scene_m],
                        "speed_m_s": canonical_number(s.speed_m_s),
                    }
                    for s in p.segments
                ],
            }

        return {
            "schema": 1,
            "mode": self.mode,
            "speed_m_s": canonical_number(self.speed_m_s),
            "accel_m_s2": canonical_number(self.accel_m_s2),
            "parameters": [canonical_number(v) for v in self.parameters],
            "fingers": {"F1": path(self.f1), "F2": path(self.f2)},
        }

    def to_canonical_json(self) -> str:
        """Sorted keys, no whitespace, floats as strings with 9 decimals (nanometre resolution)."""
        return canonical_json(self.to_canonical_dict())

    def sha256(self) -> str:
        return canonical_sha256(self.to_canonical_dict())


def canonical_number(value: float, decimals: int = 9) -> str:
    """A float as a fixed-decimal string, −0 as 0: equal values hash equally (trajectory, plan, calibration)."""
    if not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    text, zero = f"{value:.{decimals}f}", f"{0.0:.{decimals}f}"
    return zero if text == "-" + zero else text


def canonical_json(document: Any) -> str:
    return json.dumps(document, sort_keys=True, separators=(",", ":"))


def canonical_sha256(document: Any) -> str:
    """SHA-256 of a canonical document's compact, sorted JSON text."""
    return hashlib.sha256(canonical_json(document).encode("utf-8")).hexdigest()


def _pickup_pairs(points: Mapping[str, list[Point3]], phases: Sequence[str], mode: Mode) -> list[tuple[int, int]]:
    """A pickup's segments as (first, last) point indices; ``phases[k]`` is the phase of point k's frame."""
    count = len(points["F1"])
    if count < 2:
        return []
    if mode == "per_interval":
        arrays = {n: np.asarray(points[n], dtype=float) for n in DRIVEN_FINGERS}
        pairs = []
        first = 0
        while first < count - 1:
            last, step = first + 1, 1
            while last + step < count and _straight(arrays, first, last + step):  # gallop, then halve: every
                last += step  # accepted end is checked
                step *= 2
            while step > 1:
                step //= 2
                if last + step < count and _straight(arrays, first, last + step):
                    last += step
            while last - 1 > first and _coincide(points, last - 1, last):  # end at the first of repeated frames
                last -= 1
            pairs.append((first, last))
            first = last
    else:
        motions = []
        for k, phase in enumerate(phases):
            if phase not in PICKUP_MOTION_PHASES:
                raise TrajectoryFormatError(f"pickup frame of point {k} has phase {phase!r}, not one of {sorted(PICKUP_MOTION_PHASES)}")
            motions.append(PICKUP_MOTION_PHASES[phase])
        ends = [k for k in range(count - 1) if motions[k + 1] != motions[k]] + [count - 1]
        pairs = list(zip([0, *ends[:-1]], ends))
    return [(a, b) for a, b in pairs if max(math.dist(points[n][a], points[n][b]) for n in DRIVEN_FINGERS) > STRAIGHT_TOLERANCE_M]


def _coincide(points: Mapping[str, list[Point3]], a: int, b: int) -> bool:
    return all(math.dist(points[n][a], points[n][b]) <= STRAIGHT_TOLERANCE_M for n in DRIVEN_FINGERS)


def _straight(points: Mapping[str, np.ndarray], first: int, last: int) -> bool:
    """Whether one straight segment per finger from point ``first`` to ``last``, both run together
    (the same fraction of their segments at every instant) and forward, passes within
    ``STRAIGHT_TOLERANCE_M`` of both fingers' points in between."""
    paths = {n: points[n][first : last + 1] for n in DRIVEN_FINGERS}
    deltas = {n: path[-1] - path[0] for n, path in paths.items()}
    reference = max(DRIVEN_FINGERS, key=lambda n: float(np.linalg.norm(deltas[n])))
    length = float(np.linalg.norm(deltas[reference]))
    if length <= STRAIGHT_TOLERANCE_M:
        return all(float(np.abs(path - path[0]).max()) <= STRAIGHT_TOLERANCE_M for path in paths.values())
    fractions = (paths[reference] - paths[reference][0]) @ deltas[reference] / length**2
    slack = STRAIGHT_TOLERANCE_M / length
    if np.any(np.diff(fractions) < -slack) or fractions.min() < -slack or fractions.max() > 1 + slack:
        return False
    return all(
        float(np.linalg.norm(path - (path[0] + fractions[:, None] * deltas[n]), axis=1).max()) <= STRAIGHT_TOLERANCE_M
        for n, path in paths.items()
    )


def _points(points_m: np.ndarray) -> list[Point3]:
    """(k, 2) or (k, 3) points as 3D tuples of floats (z = 0 where not given)."""
    points = np.asarray(points_m, dtype=float)
    return [(float(p[0]), float(p[1]), float(p[2]) if len(p) == 3 else 0.0) for p in points]
