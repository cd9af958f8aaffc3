"""Per-rig calibration (TOML): purpose, scene-to-Cobra transform, tool, Barrett mechanism, console
limits, home and workcell.

Frames: *scene* is the solver's frame (metres, the 2D plane is z = 0); *base* is the Cobra's base
frame (V+ world, millimetres); *flange* is the Cobra's tool flange. ``T_base_scene`` maps scene
points into the base frame.

``purpose`` says what a rig file is for: ``"simulated"`` (the simulated backend's rigs), ``"test"``
(the test bench of the hardware tests) or ``"real"`` (a measured rig); the real backend accepts
only ``"real"``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hardware.adept.kinematics import Elbow
from hardware.adept.simple_message import CobraPose
from hardware.errors import ConfigurationError
from hardware.facts import DeviceFacts
from hardware.trajectory import canonical_number


def rotation_zyx(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    z, y, x = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    rz = np.array([[math.cos(z), -math.sin(z), 0], [math.sin(z), math.cos(z), 0], [0, 0, 1]])
    ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    rx = np.array([[1, 0, 0], [0, math.cos(x), -math.sin(x)], [0, math.sin(x), math.cos(x)]])
    return rz @ ry @ rx


def rotation_zyz(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """V+ orientation convention: R = Rz(yaw) Ry(pitch) Rz(roll)."""
    return rotation_zyx(yaw_deg, pitch_deg, 0.0) @ rotation_zyx(roll_deg, 0.0, 0.0)


@dataclass(frozen=True)
class CobraCalibration:
    """``T_base_scene`` as a 4x4 (metres), the fingertip centre in the flange frame, the tool yaw."""

    T_base_scene: np.ndarray
    fingertip_flange_m: tuple[float, float, float]
    tool_yaw_deg: float
    elbow: Elbow


@dataclass(frozen=True)
class BarrettCalibration:
    """The linear mechanism pushed by one Barrett finger.

    ``origin_scene_m`` is the F2 fingertip centre when the mechanism reads 0 mm; ``axis_scene`` is
    the unit direction in which the mechanism position grows; ``table_mm`` -> ``table_counts`` is
    the measured mapping, interpolated linearly and strictly increasing in both columns.

    ``mount`` says what carries the mechanism. ``"scene"`` (the default, the thesis' §4.4 rig): it
    is fixed beside the object. ``"arm"``: the hand and its mechanism are carried by the Cobra
    together with F1, so F2 moves with the arm plus the mechanism's travel (a pickup lifts both
    fingers with the arm while the finger holds its counts). Then ``origin_from_f1_m`` is the F2
    fingertip centre minus the F1 fingertip centre when the mechanism reads 0 mm, and it and
    ``axis_scene`` are in scene axes: the arm only translates (every pose keeps the tool yaw and
    pitch), so both are constant in the scene; measure them again if ``tool_yaw_deg`` changes.
    ``origin_scene_m`` is then undefined (NaN): use ``origin_at``.
    """

    motor: str
    origin_scene_m: tuple[float, float, float]
    axis_scene: tuple[float, float, float]
    table_mm: tuple[float, ...]
    table_counts: tuple[float, ...]
    mount: str = "scene"
    origin_from_f1_m: tuple[float, float, float] | None = None

    @property
    def carried_by_arm(self) -> bool:
        return self.mount == "arm"

    def origin_at(self, f1_scene_m: Any) -> np.ndarray:
        """The F2 fingertip centre at mechanism 0 mm when the F1 fingertip centre is at ``f1_scene_m``."""
        if self.carried_by_arm:
            assert self.origin_from_f1_m is not None
            return np.asarray(f1_scene_m, dtype=float) + np.asarray(self.origin_from_f1_m)
        return np.asarray(self.origin_scene_m, dtype=float)

    def mechanism_mm(self, f2_scene_m: Any, f1_scene_m: Any) -> float:
        """The mechanism position (mm) that puts F2 at ``f2_scene_m`` (projected on the axis) with F1 at ``f1_scene_m``."""
        return float((np.asarray(f2_scene_m, dtype=float) - self.origin_at(f1_scene_m)) @ np.asarray(self.axis_scene)) * 1000.0

    def off_line_m(self, f2_scene_m: Any, f1_scene_m: Any) -> float:
        """How far ``f2_scene_m`` is from the mechanism's line (with F1 at ``f1_scene_m``): F2 can only be on it."""
        offset = np.asarray(f2_scene_m, dtype=float) - self.origin_at(f1_scene_m)
        axis = np.asarray(self.axis_scene)
        return float(np.linalg.norm(offset - (offset @ axis) * axis))

    def mechanism_displacement_m(self, f2_start: Any, f2_end: Any, f1_start: Any, f1_end: Any) -> np.ndarray:
        """The mechanism's own travel (scene axes) while F2 and F1 go from start to end: F2's,
        less F1's when the arm carries the mechanism."""
        travel = np.asarray(f2_end, dtype=float) - np.asarray(f2_start, dtype=float)
        if self.carried_by_arm:
            travel = travel - (np.asarray(f1_end, dtype=float) - np.asarray(f1_start, dtype=float))
        return travel

    def counts_from_mm(self, position_mm: float) -> float:
        return float(np.interp(position_mm, self.table_mm, self.table_counts))

    def mm_from_counts(self, counts: float) -> float:
        return float(np.interp(counts, self.table_counts, self.table_mm))

    def counts_per_mm_max(self, low_mm: float, high_mm: float) -> float:
        """Steepest slope of the table over [low_mm, high_mm] (for the velocity bound)."""
        lo, hi = sorted((low_mm, high_mm))
        mm = np.asarray(self.table_mm)
        counts = np.asarray(self.table_counts)
        slopes = np.diff(counts) / np.diff(mm)
        overlaps = (mm[1:] >= lo) & (mm[:-1] <= hi)
        return float(slopes[overlaps].max() if overlaps.any() else slopes.max())


@dataclass(frozen=True)
class ConsoleLimits:
    """Caps and margins this rig is validated against (stricter than the devices' own)."""

    max_speed_m_s: float
    max_accel_m_s2: float
    reach_margin_m: float
    z_margin_m: float
    barrett_margin_counts: int
    barrett_open_counts: int
    barrett_close_counts: int
    hsg: int
    off_axis_tolerance_m: float
    line_sample_step_m: float
    position_tolerance_counts: int
    position_tolerance_m: float
    approach_speed_m_s: float
    sync_tolerance_fraction: float
    sync_tolerance_s: float

    def sync_tolerance_for(self, duration_s: float) -> float:
        """How much the finger's and the arm's durations of a common step may differ."""
        return max(self.sync_tolerance_fraction * duration_s, self.sync_tolerance_s)


@dataclass(frozen=True)
class HomeCalibration:
    """Where every plan starts and ends: the flange pose (base frame, mm, deg) and the finger's
    counts (inside [OT, CT] minus the margin), at which an execution must find both devices; the
    finger opens to these counts when it releases. (After ``HI`` the finger is at its open stop,
    ``barrett_open_counts``: the operator brings it home before a plan runs.)"""

    flange_base_mm: tuple[float, float, float]
    yaw_deg: float
    finger_counts: int

    def arm_pose(self, facts: DeviceFacts) -> CobraPose:
        x, y, z = self.flange_base_mm
        return CobraPose(x, y, z, self.yaw_deg, facts.adept.tool_pitch_deg, 0.0)


Approach = Literal["translate-then-descend", "descend-then-translate"]
APPROACHES: tuple[Approach, ...] = ("translate-then-descend", "descend-then-translate")
Purpose = Literal["simulated", "test", "real"]
PURPOSES: tuple[Purpose, ...] = ("simulated", "test", "real")


@dataclass(frozen=True)
class KeepOutBox:
    """An axis-aligned box of the base frame (mm) that neither the flange point nor a fingertip
    centre may enter (a fixture, the mechanism's housing, a post)."""

    name: str
    min_mm: tuple[float, float, float]
    max_mm: tuple[float, float, float]

    def contains(self, point_mm: Any) -> bool:
        return all(lo <= float(v) <= hi for v, lo, hi in zip(point_mm, self.min_mm, self.max_mm, strict=True))


@dataclass(frozen=True)
class WorkcellCalibration:
    """What surrounds the fingers, in the Cobra base frame (mm).

    Fingertip centres stay ``fingertip_clearance_mm`` above the table plane ``z = table_z_base_mm``
    and at least ``min_finger_separation_mm`` apart; nothing enters a keep-out box. The arm moves
    between home and the trajectory only along axis-aligned legs: ``"translate-then-descend"``
    goes vertically to ``safe_z_base_mm`` (the flange height at which it translates), translates
    above the start and descends onto it; ``"descend-then-translate"`` descends to the start's
    height first, then translates. The retract retraces the approach in reverse.
    """

    table_z_base_mm: float
    fingertip_clearance_mm: float
    min_finger_separation_mm: float
    safe_z_base_mm: float
    approach: Approach
    keep_out: tuple[KeepOutBox, ...]

    @property
    def lowest_fingertip_z_mm(self) -> float:
        return self.table_z_base_mm + self.fingertip_clearance_mm


@dataclass(frozen=True)
class RigCalibration:
    name: str
    purpose: Purpose
    cobra: CobraCalibration
    barrett: BarrettCalibration
    limits: ConsoleLimits
    home: HomeCalibration
    workcell: WorkcellCalibration

    def to_canonical_dict(self) -> dict[str, Any]:
        """Every calibrated value, rounded to nanometres / nano-units, for the plan hash."""
        workcell = {**self.workcell.__dict__, "keep_out": [box.__dict__ for box in self.workcell.keep_out]}
        return _canonical(
            {
                "name": self.name,
                "purpose": self.purpose,
                "cobra": {
                    "T_base_scene": self.cobra.T_base_scene.tolist(),
                    "fingertip_flange_m": self.cobra.fingertip_flange_m,
                    "tool_yaw_deg": self.cobra.tool_yaw_deg,
                    "elbow": self.cobra.elbow,
                },
                "barrett": self.barrett.__dict__,
                "limits": self.limits.__dict__,
                "home": self.home.__dict__,
                "workcell": workcell,
            }
        )


def _canonical(value: Any) -> Any:
    """JSON-ready with floats as fixed 9-decimal strings, so equal calibrations hash equally."""
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    return canonical_number(float(value))


def _get(table: dict[str, Any], key: str, section: str) -> Any:
    if key not in table:
        raise ConfigurationError(f"calibration: [{section}] lacks '{key}'")
    return table[key]


def _vector3(value: Any, key: str) -> tuple[float, float, float]:
    if not (isinstance(value, list) and len(value) == 3):
        raise ConfigurationError(f"calibration: '{key}' must be a list of 3 numbers, not {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]))


def _number(table: dict[str, Any], key: str, section: str) -> float:
    value = _get(table, key, section)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigurationError(f"calibration: [{section}] '{key}' must be a finite number, not {value!r}")
    return float(value)


def _purpose(data: dict[str, Any]) -> Purpose:
    if "purpose" not in data:
        raise ConfigurationError(f"calibration: the rig file lacks the top-level 'purpose' (one of {list(PURPOSES)})")
    purpose = data["purpose"]
    if purpose not in PURPOSES:
        raise ConfigurationError(f"calibration: 'purpose' must be one of {list(PURPOSES)}, not {purpose!r}")
    return purpose


def _keep_out_box(table: Any, index: int) -> KeepOutBox:
    section = f"workcell.keep_out {index}"
    if not isinstance(table, dict):
        raise ConfigurationError(f"calibration: [[workcell.keep_out]] {index} is not a table")
    unknown = set(table) - {"name", "min_mm", "max_mm"}
    if unknown:
        raise ConfigurationError(f"calibration: [{section}] has unknown keys {sorted(unknown)}")
    name = _get(table, "name", section)
    if not isinstance(name, str) or not name:
        raise ConfigurationError(f"calibration: [{section}] 'name' must be a non-empty string")
    low = _vector3(_get(table, "min_mm", section), "min_mm")
    high = _vector3(_get(table, "max_mm", section), "max_mm")
    if not all(a < b for a, b in zip(low, high, strict=True)):
        raise ConfigurationError(f"calibration: keep-out box '{name}': min_mm {list(low)} must be below max_mm {list(high)} on every axis")
    return KeepOutBox(name, low, high)


def _workcell(data: dict[str, Any]) -> WorkcellCalibration:
    table = _get(data, "workcell", "root")
    known = set(WorkcellCalibration.__dataclass_fields__)
    unknown = set(table) - known
    if unknown:
        raise ConfigurationError(f"calibration: [workcell] has unknown keys {sorted(unknown)}")
    approach = _get(table, "approach", "workcell")
    if approach not in APPROACHES:
        raise ConfigurationError(f"calibration: [workcell] approach must be one of {list(APPROACHES)}, not {approach!r}")
    boxes = table.get("keep_out", [])
    if not isinstance(boxes, list):
        raise ConfigurationError("calibration: [workcell] keep_out must be an array of tables ([[workcell.keep_out]])")
    workcell = WorkcellCalibration(
        table_z_base_mm=_number(table, "table_z_base_mm", "workcell"),
        fingertip_clearance_mm=_number(table, "fingertip_clearance_mm", "workcell"),
        min_finger_separation_mm=_number(table, "min_finger_separation_mm", "workcell"),
        safe_z_base_mm=_number(table, "safe_z_base_mm", "workcell"),
        approach=approach,
        keep_out=tuple(_keep_out_box(box, i) for i, box in enumerate(boxes)),
    )
    if workcell.fingertip_clearance_mm < 0 or workcell.min_finger_separation_mm < 0:
        raise ConfigurationError("calibration: [workcell] fingertip_clearance_mm and min_finger_separation_mm must not be negative")
    names = [box.name for box in workcell.keep_out]
    if len(set(names)) != len(names):
        raise ConfigurationError(f"calibration: [workcell] keep-out box names must be unique, not {names}")
    return workcell


def parse_calibration(data: dict[str, Any], name: str) -> RigCalibration:
    purpose = _purpose(data)
    cobra = _get(data, "cobra", "root")
    T = np.eye(4)
    T[:3, :3] = rotation_zyx(*_vector3(_get(cobra, "rotation_base_scene_zyx_deg", "cobra"), "rotation_base_scene_zyx_deg"))
    T[:3, 3] = _vector3(_get(cobra, "translation_base_scene_m", "cobra"), "translation_base_scene_m")
    elbow = _get(cobra, "elbow", "cobra")
    if elbow not in ("righty", "lefty"):
        raise ConfigurationError(f"calibration: [cobra] elbow must be 'righty' or 'lefty', not {elbow!r}")
    cobra_cal = CobraCalibration(
        T_base_scene=T,
        fingertip_flange_m=_vector3(_get(cobra, "fingertip_flange_m", "cobra"), "fingertip_flange_m"),
        tool_yaw_deg=float(_get(cobra, "tool_yaw_deg", "cobra")),
        elbow=elbow,
    )
    barrett = _get(data, "barrett", "root")
    axis = np.asarray(_vector3(_get(barrett, "axis_scene", "barrett"), "axis_scene"))
    if not math.isclose(float(np.linalg.norm(axis)), 1.0, abs_tol=1e-6):
        raise ConfigurationError(f"calibration: [barrett] axis_scene must be a unit vector, has norm {np.linalg.norm(axis):.6f}")
    table_mm = tuple(float(v) for v in _get(barrett, "table_mm", "barrett"))
    table_counts = tuple(float(v) for v in _get(barrett, "table_counts", "barrett"))
    if len(table_mm) != len(table_counts) or len(table_mm) < 2:
        raise ConfigurationError("calibration: [barrett] table_mm and table_counts need the same length >= 2")
    if np.any(np.diff(table_mm) <= 0) or np.any(np.diff(table_counts) <= 0):
        raise ConfigurationError("calibration: [barrett] table_mm and table_counts must both increase strictly")
    mount = barrett.get("mount", "scene")
    if mount == "scene":
        if "origin_from_f1_m" in barrett:
            raise ConfigurationError("calibration: [barrett] origin_from_f1_m is for mount = 'arm'; a fixed mechanism has origin_scene_m")
        origin, origin_from_f1 = _vector3(_get(barrett, "origin_scene_m", "barrett"), "origin_scene_m"), None
    elif mount == "arm":
        if "origin_scene_m" in barrett:
            raise ConfigurationError(
                "calibration: [barrett] mount = 'arm' moves the mechanism with F1: give origin_from_f1_m, not origin_scene_m"
            )
        origin, origin_from_f1 = (math.nan, math.nan, math.nan), _vector3(_get(barrett, "origin_from_f1_m", "barrett"), "origin_from_f1_m")
    else:
        raise ConfigurationError(f"calibration: [barrett] mount must be 'scene' or 'arm', not {mount!r}")
    barrett_cal = BarrettCalibration(
        motor=str(_get(barrett, "motor", "barrett")),
        origin_scene_m=origin,
        axis_scene=(float(axis[0]), float(axis[1]), float(axis[2])),
        table_mm=table_mm,
        table_counts=table_counts,
        mount=mount,
        origin_from_f1_m=origin_from_f1,
    )
    limits = _get(data, "limits", "root")
    fields = ConsoleLimits.__dataclass_fields__
    missing = set(fields) - set(limits)
    if missing:
        raise ConfigurationError(f"calibration: [limits] lacks {sorted(missing)}")
    limit_values = {k: (int(limits[k]) if fields[k].type == "int" else float(limits[k])) for k in fields}
    console = ConsoleLimits(**limit_values)
    if console.max_speed_m_s <= 0 or console.max_accel_m_s2 <= 0 or console.approach_speed_m_s <= 0:
        raise ConfigurationError("calibration: [limits] speeds and acceleration must be positive")
    if console.sync_tolerance_fraction < 0 or console.sync_tolerance_s < 0:
        raise ConfigurationError("calibration: [limits] sync_tolerance_fraction and sync_tolerance_s must not be negative")
    home = _get(data, "home", "root")
    flange = _vector3(_get(home, "flange_base_mm", "home"), "flange_base_mm")
    home_cal = HomeCalibration(flange, float(_get(home, "yaw_deg", "home")), int(_get(home, "finger_counts", "home")))
    low, high = console.barrett_open_counts + console.barrett_margin_counts, console.barrett_close_counts - console.barrett_margin_counts
    if not low <= home_cal.finger_counts <= high:
        raise ConfigurationError(
            f"calibration: [home] finger_counts {home_cal.finger_counts} outside [{low}, {high}] ([OT, CT] minus the margin)"
        )
    return RigCalibration(str(data.get("name", name)), purpose, cobra_cal, barrett_cal, console, home_cal, _workcell(data))


def load_calibration(path: Path | None = None) -> RigCalibration:
    """Read a rig file; ``None`` reads the packaged ``rigs/simulated.toml`` (the simulated rig)."""
    if path is None:
        text = resources.files("hardware").joinpath("rigs/simulated.toml").read_text(encoding="utf-8")
        name = "simulated"
    else:
        text = Path(path).read_text(encoding="utf-8")
        name = Path(path).stem
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"calibration {name}: not valid TOML: {exc}") from exc
    return parse_calibration(data, name)
