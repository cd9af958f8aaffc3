"""Per-rig calibration (TOML): scene-to-Cobra transform, tool, Barrett mechanism, console limits.

Frames: *scene* is the solver's frame (metres, the 2D plane is z = 0); *base* is the Cobra's base
frame (V+ world, millimetres); *flange* is the Cobra's tool flange. ``T_base_scene`` maps scene
points into the base frame.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from hardware.adept.kinematics import Elbow
from hardware.errors import ConfigurationError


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
    """

    motor: str
    origin_scene_m: tuple[float, float, float]
    axis_scene: tuple[float, float, float]
    table_mm: tuple[float, ...]
    table_counts: tuple[float, ...]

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


@dataclass(frozen=True)
class RigCalibration:
    name: str
    cobra: CobraCalibration
    barrett: BarrettCalibration
    limits: ConsoleLimits


def _get(table: dict[str, Any], key: str, section: str) -> Any:
    if key not in table:
        raise ConfigurationError(f"calibration: [{section}] lacks '{key}'")
    return table[key]


def _vector3(value: Any, key: str) -> tuple[float, float, float]:
    if not (isinstance(value, list) and len(value) == 3):
        raise ConfigurationError(f"calibration: '{key}' must be a list of 3 numbers, not {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]))


def parse_calibration(data: dict[str, Any], name: str) -> RigCalibration:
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
    barrett_cal = BarrettCalibration(
        motor=str(_get(barrett, "motor", "barrett")),
        origin_scene_m=_vector3(_get(barrett, "origin_scene_m", "barrett"), "origin_scene_m"),
        axis_scene=(float(axis[0]), float(axis[1]), float(axis[2])),
        table_mm=table_mm,
        table_counts=table_counts,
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
    return RigCalibration(str(data.get("name", name)), cobra_cal, barrett_cal, console)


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
