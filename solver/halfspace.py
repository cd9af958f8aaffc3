"""A rigid body bounded by a plane (a line in 2D): the geometry the planar `FlatTip` and the solid
`Platen` (and the table) share."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from solver.arrays import FloatArray


@dataclass(frozen=True)
class HalfSpace:
    """The half-space behind a plane through the body's reference point; `normal_vector` (unit after
    construction) points from the plane into the object. Points are relative to the reference point,
    (k, d) metres, d = `dimension`."""

    normal_vector: tuple[float, ...]
    dimension: ClassVar[int]

    def __post_init__(self) -> None:
        vector = np.asarray(self.normal_vector, dtype=float)
        if vector.shape != (self.dimension,) or not np.all(np.isfinite(vector)) or np.linalg.norm(vector) == 0:
            raise ValueError(f"normal_vector must be a finite non-zero {self.dimension}-vector, got {self.normal_vector}")
        object.__setattr__(self, "normal_vector", tuple(float(v) for v in vector / np.linalg.norm(vector)))

    @property
    def unit_normal(self) -> FloatArray:
        return np.array(self.normal_vector)

    def gap(self, relative: FloatArray) -> FloatArray:
        """Signed distance (k,) of points from the plane, m (negative inside the body)."""
        return relative @ self.unit_normal

    def gap_rate(self, relative: FloatArray, rate: FloatArray) -> FloatArray:
        return rate @ self.unit_normal

    def project(self, relative: FloatArray) -> FloatArray:
        """The nearest points of the plane, (k, d)."""
        return relative - np.multiply.outer(relative @ self.unit_normal, self.unit_normal)

    def entry_parameter(self, start: FloatArray, rate: FloatArray) -> FloatArray:
        """For points moving as start + rate·s (k, d), the first s > 0 at which each reaches the plane (inf: never)."""
        gap, gap_rate = start @ self.unit_normal, rate @ self.unit_normal
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where((gap > 0) & (gap_rate < 0), -gap / gap_rate, np.inf)
