"""Rigid contact bodies of the 3D pickup (thesis §5.4): hemispherical fingertips, the table plane and platens.

Every position is relative to the body's reference point (the tip centre O, or a point of the
table plane), metres, scene frame (z up). A sliding contact node keeps its position on the body's
surface as a function of two slip coordinates ξ = (ξ₁, ξ₂), metres along the tangents t̂₁, t̂₂
(`tangent_basis`) at the point p̃ where a step of its slip starts:

- on a fingertip, mapped onto the sphere by the central (gnomonic) projection
  q = r·u/|u|, u = p̃/r + (ξ₁t̂₁ + ξ₂t̂₂)/r: the node may slide in any direction (the thesis'
  great circle (5.12) is the path of a slip whose direction does not turn);
- on the table, the in-plane translation q = p̃ + ξ₁t̂₁ + ξ₂t̂₂ (the d·α̂ of (5.11), with the
  direction α̂ free). A `Platen` is the same plane with any fixed normal (a rigid plate pressing
  from above has n̂ = −z).

`normal` is the unit normal pointing from the body into the object.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from solver.arrays import FloatArray
from solver.halfspace import HalfSpace

from solver.tips import RoundTip


@dataclass(frozen=True)
class HemisphericalTip(RoundTip):
    """A rigid spherical fingertip of `radius` (m); the whole sphere is taken as the contact surface."""

    def normal(self, relative: FloatArray) -> FloatArray:
        """Outward unit normals (k, 3) at surface points (k, 3)."""
        normals: FloatArray = relative / np.linalg.norm(relative, axis=-1, keepdims=True)
        return normals

    def project(self, relative: FloatArray) -> FloatArray:
        """The surface point nearest to `relative` (3,)."""
        return self.radius * relative / np.linalg.norm(relative)

    def tangent_basis(self, relative: FloatArray) -> FloatArray:
        """(k, 2, 3) orthonormal tangents t̂₁, t̂₂ (t̂₁ × t̂₂ = n̂) of the sphere at surface points (k, 3)."""
        return _tangent_bases(self.normal(relative))

    def slide(self, start: FloatArray, basis: FloatArray, coordinates: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Slip of p points on the sphere by the gnomonic map: positions (p, 3), dposition/dξ (p, 2, 3), dnormal/dξ (p, 2, 3).

        start: (p, 3) relative positions at ξ = 0; basis: (p, 2, 3) tangents there; coordinates:
        (p, 2) metres, q = r·u/|u| with u = start/r + (ξ₁t̂₁ + ξ₂t̂₂)/r.
        """
        u = start / self.radius + np.einsum("pj,pji->pi", coordinates, basis) / self.radius
        length = np.linalg.norm(u, axis=1, keepdims=True)
        direction = u / length
        along = np.einsum("pji,pi->pj", basis, direction)
        derivative = (basis - along[:, :, None] * direction[:, None, :]) / length[:, :, None]
        return self.radius * direction, derivative, derivative / self.radius


@dataclass(frozen=True)
class Platen(HalfSpace):
    """A rigid plane through the body's reference point; `normal_vector` points from it into the object.

    The table is the platen with normal +z (`TablePlane`); a plate pressing from above has −z.
    """

    normal_vector: tuple[float, float, float]
    dimension: ClassVar[int] = 3

    def normal(self, relative: FloatArray) -> FloatArray:
        return np.broadcast_to(self.unit_normal, np.shape(relative)).copy()

    def tangent_basis(self, relative: FloatArray) -> FloatArray:
        """(k, 2, 3) two orthonormal in-plane unit vectors (x̂ and ŷ for a horizontal plane) for points (k, 3)."""
        return np.broadcast_to(_tangent_bases(self.unit_normal)[0], (len(relative), 2, 3)).copy()

    def slide(self, start: FloatArray, basis: FloatArray, coordinates: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The two in-plane translations (the d·α̂ of 5.11 with α̂ free): positions (p, 3), derivatives (p, 2, 3), zero dnormal."""
        position = start + np.einsum("pj,pji->pi", coordinates, basis)
        return position, basis.copy(), np.zeros_like(basis)


@dataclass(frozen=True)
class TablePlane(Platen):
    """The horizontal supporting plane 𝒫 through the body's reference point; its normal is +z."""

    normal_vector: tuple[float, float, float] = (0.0, 0.0, 1.0)


def _tangent_bases(normals: FloatArray) -> FloatArray:
    """(k, 2, 3) orthonormal t̂₁, t̂₂ with t̂₁ × t̂₂ = n̂ for unit normals (k, 3): t̂₁ is x̂ (ŷ where n̂
    is within 26° of ±x̂) made orthogonal to n̂ (x̂, ŷ for n̂ = ±z up to the sign of ŷ)."""
    normals = np.asarray(normals, dtype=float).reshape(-1, 3)
    helper = np.where((np.abs(normals[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    first = helper - np.sum(helper * normals, axis=1, keepdims=True) * normals
    first /= np.linalg.norm(first, axis=1, keepdims=True)
    return np.stack([first, np.cross(normals, first)], axis=1)


ContactShape = HemisphericalTip | Platen
