"""Rigid contact bodies of the 3D pickup (thesis §5.4): hemispherical fingertips and the table plane.

Every position is relative to the body's reference point (the tip centre O, or a point of the
table plane), metres, scene frame (z up). A sliding contact node keeps its position on the body's
surface as a function of slip coordinates ξ fixed at slip onset:

- on a fingertip (5.12), one coordinate, the rotation angle θ (radians) about the axis N̂ through O:
  q = c·(p̃ − O) + s·N̂ × (p̃ − O) with c = cos θ, s = sin θ, so (5.14) c² + s² = 1 holds by
  construction; N̂ is chosen at onset so that θ > 0 moves the node opposite the tangential
  force f⊥ (the thesis' N̂ ∥ n̂ × f⊥ with θ < 0);
- on the table (5.11), one coordinate d (metres) along the fixed horizontal direction α̂ opposite
  f⊥ at onset; a frictionless table (μ = 0) gives two, the x and y translations.

`normal` is the unit normal pointing from the body into the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.tips import RoundTip

Z_AXIS = np.array([0.0, 0.0, 1.0])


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
        """(2, 3): row 0 the rotation axis N̂ = f⊥ × n̂ / |f⊥| of (5.12) (θ > 0 moves opposite f⊥)."""
        if frictionless:
            raise ValueError("frictionless sliding on a fingertip is not modelled: give the finger mu > 0")
        axis = np.cross(tangential_force, self.normal(relative[None])[0])
        basis = np.zeros((2, 3))
        basis[0] = axis / np.linalg.norm(axis)
        return basis

    def slide(self, start: np.ndarray, basis: np.ndarray, coordinates: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Great-circle slip (5.12) of p points: positions (p, 3), dposition/dθ (p, 2, 3), dnormal/dθ (p, 2, 3).

        start: (p, 3) relative positions at ξ = 0; basis: (p, 2, 3), row 0 the axis N̂ (⟂ start);
        coordinates: (p, 2), column 0 the angle θ (radians), column 1 unused.
        """
        theta = coordinates[:, :1]
        turned = np.cross(basis[:, 0], start)
        position = np.cos(theta) * start + np.sin(theta) * turned
        derivative = np.zeros(start.shape[:1] + (2, 3))
        derivative[:, 0] = -np.sin(theta) * start + np.cos(theta) * turned
        return position, derivative, derivative / self.radius

    def slip_speed(self) -> float:
        """Metres of slip per unit slip coordinate (θ in radians)."""
        return self.radius


@dataclass(frozen=True)
class TablePlane:
    """The horizontal supporting plane 𝒫 through the body's reference point; its normal is +z."""

    def gap(self, relative: np.ndarray) -> np.ndarray:
        return relative[..., 2]

    def gap_rate(self, relative: np.ndarray, rate: np.ndarray) -> np.ndarray:
        return rate[..., 2]

    def normal(self, relative: np.ndarray) -> np.ndarray:
        return np.broadcast_to(Z_AXIS, np.shape(relative)).copy()

    def project(self, relative: np.ndarray) -> np.ndarray:
        return np.array([relative[0], relative[1], 0.0])

    def entry_parameter(self, start: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """For points moving as start + rate·s (k, 3), the first s > 0 at which each reaches the plane."""
        gap, gap_rate = start[:, 2], rate[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where((gap > 0) & (gap_rate < 0), -gap / gap_rate, np.inf)

    def slip_basis(self, relative: np.ndarray, tangential_force: np.ndarray, frictionless: bool) -> np.ndarray:
        """(2, 3): the direction α̂ opposite f⊥ (5.11); frictionless: x̂ and ŷ."""
        if frictionless:
            return np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        horizontal = np.array([tangential_force[0], tangential_force[1], 0.0])
        basis = np.zeros((2, 3))
        basis[0] = -horizontal / np.linalg.norm(horizontal)
        return basis

    def slide(self, start: np.ndarray, basis: np.ndarray, coordinates: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """δ′ = d·α̂ (5.11) (or x, y when frictionless): positions (p, 3), derivatives (p, 2, 3), zero dnormal."""
        position = start + np.einsum("pj,pji->pi", coordinates, basis)
        return position, basis.copy(), np.zeros_like(basis)

    def slip_speed(self) -> float:
        return 1.0


ContactShape = HemisphericalTip | TablePlane
