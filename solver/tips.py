"""Rigid fingertip shapes seen from their reference point (the tip centre), 2D.

A contact node sliding on a tip stays on its surface at a scalar surface coordinate λ (the polar
angle θ of thesis §4.3 for a circular tip, arc length for a flat platen). Every shape gives the
surface point, the outward unit normal (pointing from the tip into the object) and the unit
tangent (direction of increasing λ) as functions of λ, and their derivatives.
All positions are relative to the tip centre, metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from solver.arrays import FloatArray
from solver.halfspace import HalfSpace


@dataclass(frozen=True)
class RoundTip:
    """A rigid round fingertip of `radius`, metres: a circle in 2D, a sphere in 3D.

    Gap, gap rate and entry root hold in any dimension d (points are (k, d), relative to the centre).
    """

    radius: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"radius (m) must be positive and finite, got {self.radius}")

    def gap(self, relative: FloatArray) -> FloatArray:
        """Signed distance (k,) of points (k, d) from the tip surface, positive outside."""
        gap: FloatArray = np.linalg.norm(relative, axis=-1) - self.radius
        return gap

    def gap_rate(self, relative: FloatArray, rate: FloatArray) -> FloatArray:
        """d(gap)/dρ (k,) of points (k, d) moving with `rate` (k, d) relative to the tip."""
        gap_rate: FloatArray = np.einsum("ij,ij->i", relative, rate) / np.linalg.norm(relative, axis=-1)
        return gap_rate

    def entry_parameter(self, start: FloatArray, rate: FloatArray) -> FloatArray:
        """For points moving as start + rate·s (k, d), the first s > 0 at which each enters the tip (inf if never).

        ‖start + rate·s‖² = r² is a quadratic in s; the entering root is the smaller one.
        """
        a = np.einsum("ij,ij->i", rate, rate)
        b = 2.0 * np.einsum("ij,ij->i", start, rate)
        c = np.einsum("ij,ij->i", start, start) - self.radius**2
        discriminant = b * b - 4.0 * a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.where(b < 0, (2.0 * c) / (-b + np.sqrt(np.maximum(discriminant, 0.0))), np.inf)
        entering = (discriminant >= 0) & (b < 0) & (c > 0) & (a > 0)
        return np.where(entering, root, np.inf)


@dataclass(frozen=True)
class CircularTip(RoundTip):
    """A semicircular (2D) fingertip of the given radius, metres; λ = polar angle θ, radians."""

    def coordinate(self, relative: FloatArray) -> FloatArray:
        return np.arctan2(relative[..., 1], relative[..., 0])

    def point(self, coordinate: FloatArray) -> FloatArray:
        return self.radius * self.normal(coordinate)

    def point_derivative(self, coordinate: FloatArray) -> FloatArray:
        return self.radius * self.tangent(coordinate)

    def normal(self, coordinate: FloatArray) -> FloatArray:
        coordinate = np.asarray(coordinate, float)
        return np.stack([np.cos(coordinate), np.sin(coordinate)], axis=-1)

    def tangent(self, coordinate: FloatArray) -> FloatArray:
        coordinate = np.asarray(coordinate, float)
        return np.stack([-np.sin(coordinate), np.cos(coordinate)], axis=-1)

    def normal_derivative(self, coordinate: FloatArray) -> FloatArray:
        return self.tangent(coordinate)

    def tangent_derivative(self, coordinate: FloatArray) -> FloatArray:
        return -self.normal(coordinate)

    def project(self, relative: FloatArray) -> FloatArray:
        """The surface point nearest to `relative` (2,)."""
        return self.radius * relative / np.linalg.norm(relative)


@dataclass(frozen=True)
class FlatTip(HalfSpace):
    """A rigid flat platen (a half-plane) through the tip centre; `normal` points into the object.

    Its surface coordinate is the distance along the tangent t̂ (n̂ turned by +90°) from the centre.
    """

    normal_vector: tuple[float, float]
    dimension: ClassVar[int] = 2

    @property
    def _t(self) -> FloatArray:
        n = self.unit_normal
        return np.array([-n[1], n[0]])

    def coordinate(self, relative: FloatArray) -> FloatArray:
        return relative @ self._t

    def point(self, coordinate: FloatArray) -> FloatArray:
        point: FloatArray = np.multiply.outer(np.asarray(coordinate, float), self._t)
        return point

    def point_derivative(self, coordinate: FloatArray) -> FloatArray:
        return np.broadcast_to(self._t, np.shape(coordinate) + (2,)).copy()

    def normal(self, coordinate: FloatArray) -> FloatArray:
        return np.broadcast_to(self.unit_normal, np.shape(coordinate) + (2,)).copy()

    def tangent(self, coordinate: FloatArray) -> FloatArray:
        return np.broadcast_to(self._t, np.shape(coordinate) + (2,)).copy()

    def normal_derivative(self, coordinate: FloatArray) -> FloatArray:
        return np.zeros(np.shape(coordinate) + (2,))

    def tangent_derivative(self, coordinate: FloatArray) -> FloatArray:
        return np.zeros(np.shape(coordinate) + (2,))


TipShape = CircularTip | FlatTip


def largest_touching_radius(point: FloatArray, normal: FloatArray, others: FloatArray) -> float:
    """The largest radius (m) of a circle touching `point` (2,) from the side of the unit `normal`
    (centre point + r·n̂) with none of the points `others` (k, 2) strictly inside it; inf if no
    radius is too large.

    |q − (p + r n̂)|² ≥ r² ⇔ r ≤ |q − p|² / (2 n̂·(q − p)) for every q with n̂·(q − p) > 0.
    """
    offsets = np.asarray(others, dtype=float) - np.asarray(point, dtype=float)
    along = offsets @ np.asarray(normal, dtype=float)
    ahead = along > 0
    if not np.any(ahead):
        return float("inf")
    return float(np.min(np.einsum("ij,ij->i", offsets[ahead], offsets[ahead]) / (2.0 * along[ahead])))
