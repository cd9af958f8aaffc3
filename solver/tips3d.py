"""Rigid contact bodies of the 3D pickup (thesis §5.4): hemispherical fingertips, the table plane and platens.

Every position is relative to the body's reference point (the tip centre O, or a point of the
table plane), metres, scene frame (z up). A sliding contact node keeps its position on the body's
surface as a function of slip coordinates ξ fixed at slip onset:

- on a fingertip (5.12), one coordinate, the rotation angle θ (radians) about the axis N̂ through O:
  q = c·(p̃ − O) + s·N̂ × (p̃ − O) with c = cos θ, s = sin θ, so (5.14) c² + s² = 1 holds by
  construction; N̂ is chosen at onset so that θ > 0 moves the node opposite the tangential
  force f⊥ (the thesis' N̂ ∥ n̂ × f⊥ with θ < 0);
- on a frictionless fingertip (μ = 0), two coordinates (ξ₁, ξ₂), metres along the tangents t̂₁, t̂₂
  at onset, mapped onto the sphere by the central (gnomonic) projection
  q = r·u/|u|, u = n̂₀ + (ξ₁t̂₁ + ξ₂t̂₂)/r: the node may slide in any direction;
- on the table (5.11), one coordinate d (metres) along the fixed horizontal direction α̂ opposite
  f⊥ at onset; a frictionless table (μ = 0) gives two, the x and y translations. A `Platen` is
  the same plane with any fixed normal (a rigid plate pressing from above has n̂ = −z).

`normal` is the unit normal pointing from the body into the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.tips import RoundTip


@dataclass(frozen=True)
class HemisphericalTip(RoundTip):
    """A rigid spherical fingertip of `radius` (m); the whole sphere is taken as the contact surface."""

    def normal(self, relative: np.ndarray) -> np.ndarray:
        """Outward unit normals (k, 3) at surface points (k, 3)."""
        return relative / np.linalg.norm(relative, axis=-1, keepdims=True)

    def project(self, relative: np.ndarray) -> np.ndarray:
        """The surface point nearest to `relative` (3,)."""
        return self.radius * relative / np.linalg.norm(relative)


    def slip_basis(self, relative: np.ndarray, tangential_force: np.ndarray, frictionless: bool) -> np.ndarray:
        """(2, 3): row 0 the rotation axis N̂ = f⊥ × n̂ / |f⊥| of (5.12) (θ > 0 moves opposite f⊥), row 1 zero;
        frictionless: the two orthonormal tangents t̂₁, t̂₂ at `relative`."""
        normal = self.normal(relative[None])[0]
        if frictionless:
            return _tangent_basis(normal)
        axis = np.cross(tangential_force, normal)
        basis = np.zeros((2, 3))
        basis[0] = axis / np.linalg.norm(axis)
        return basis

    def slide(self, start: np.ndarray, basis: np.ndarray, coordinates: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Slip of p points on the sphere: positions (p, 3), dposition/dξ (p, 2, 3), dnormal/dξ (p, 2, 3).

        start: (p, 3) relative positions at ξ = 0. A row whose basis row 1 is zero slides on the
        great circle (5.12): basis row 0 the axis N̂ (⟂ start), coordinate 0 the angle θ (radians),
        coordinate 1 unused. A row with both basis rows set (the tangents t̂₁, t̂₂ of a frictionless
        tip) slides by the gnomonic map of the module docstring, coordinates in metres.
        """
        theta = coordinates[:, :1]
        turned = np.cross(basis[:, 0], start)
        position = np.cos(theta) * start + np.sin(theta) * turned
        derivative = np.zeros(start.shape[:1] + (2, 3))
        derivative[:, 0] = -np.sin(theta) * start + np.cos(theta) * turned
        free = np.flatnonzero(np.any(basis[:, 1] != 0.0, axis=1))
        if len(free):
            u = start[free] / self.radius + np.einsum("pj,pji->pi", coordinates[free], basis[free]) / self.radius
            length = np.linalg.norm(u, axis=1, keepdims=True)
            direction = u / length
            position[free] = self.radius * direction
            along = np.einsum("pji,pi->pj", basis[free], direction)
            derivative[free] = (basis[free] - along[:, :, None] * direction[:, None, :]) / length[:, :, None]
        return position, derivative, derivative / self.radius

    def slip_speed(self) -> float:
        """Metres of slip per unit slip coordinate (θ in radians)."""
        return self.radius


@dataclass(frozen=True)
class Platen:
    """A rigid plane through the body's reference point; `normal_vector` points from it into the object.

    The table is the platen with normal +z (`TablePlane`); a plate pressing from above has −z.
    """

    normal_vector: tuple[float, float, float]

    def __post_init__(self) -> None:
        vector = np.asarray(self.normal_vector, dtype=float)
        if vector.shape != (3,) or not np.all(np.isfinite(vector)) or np.linalg.norm(vector) == 0:
            raise ValueError(f"normal_vector must be a finite non-zero 3-vector, got {self.normal_vector}")
        object.__setattr__(self, "normal_vector", tuple(float(v) for v in vector / np.linalg.norm(vector)))

    @property
    def unit_normal(self) -> np.ndarray:
        return np.array(self.normal_vector)

    def gap(self, relative: np.ndarray) -> np.ndarray:
        return relative @ self.unit_normal

    def gap_rate(self, relative: np.ndarray, rate: np.ndarray) -> np.ndarray:
        return rate @ self.unit_normal

    def normal(self, relative: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.unit_normal, np.shape(relative)).copy()

    def project(self, relative: np.ndarray) -> np.ndarray:
        return relative - (relative @ self.unit_normal) * self.unit_normal

    def entry_parameter(self, start: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """For points moving as start + rate·s (k, 3), the first s > 0 at which each reaches the plane."""
        gap, gap_rate = start @ self.unit_normal, rate @ self.unit_normal
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where((gap > 0) & (gap_rate < 0), -gap / gap_rate, np.inf)

    def slip_basis(self, relative: np.ndarray, tangential_force: np.ndarray, frictionless: bool) -> np.ndarray:
        """(2, 3): the in-plane direction α̂ opposite f⊥ (5.11); frictionless: two in-plane unit vectors
        (x̂ and ŷ for a horizontal plane)."""
        if frictionless:
            return _tangent_basis(self.unit_normal)
        in_plane = self.project(np.asarray(tangential_force, dtype=float))
        basis = np.zeros((2, 3))
        basis[0] = -in_plane / np.linalg.norm(in_plane)
        return basis

    def slide(self, start: np.ndarray, basis: np.ndarray, coordinates: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """δ′ = d·α̂ (5.11) (or both in-plane translations when frictionless): positions (p, 3), derivatives (p, 2, 3), zero dnormal."""
        position = start + np.einsum("pj,pji->pi", coordinates, basis)
        return position, basis.copy(), np.zeros_like(basis)

    def slip_speed(self) -> float:
        return 1.0


@dataclass(frozen=True)
class TablePlane(Platen):
    """The horizontal supporting plane 𝒫 through the body's reference point; its normal is +z."""

    normal_vector: tuple[float, float, float] = (0.0, 0.0, 1.0)


def _tangent_basis(normal: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal t̂₁, t̂₂ with t̂₁ × t̂₂ = n̂ (x̂, ŷ for n̂ = ±z up to sign of ŷ)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    first = helper - (helper @ normal) * normal
    first /= np.linalg.norm(first)
    return np.array([first, np.cross(normal, first)])


ContactShape = HemisphericalTip | Platen
