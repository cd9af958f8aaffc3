"""Stable and pure squeezes of two point fingers (thesis §3.3–3.4, eqs. 3.13–3.17)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from solver.reduced import ContactReduction


@dataclass(frozen=True)
class SqueezeResult:
    """A unit squeeze of fingers at nodes i and j.

    direction: (2d,) unit vector (δ_i, δ_j), metres per unit squeeze magnitude ρ
    energy_per_rho2: strain energy U/ρ², J/m² (3.16 for stable, 3.17 for pure)
    contact_forces: (2, d) forces on nodes i, j under the unit squeeze, N per metre of ρ
    """

    kind: str
    nodes: tuple[int, int]
    direction: npt.NDArray[np.float64]
    energy_per_rho2: float
    contact_forces: npt.NDArray[np.float64]


def stable_squeeze_direction(p_i: npt.NDArray[np.float64], p_j: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """û of (3.14): the fingers approach each other along the line through p_i and p_j."""
    p_i, p_j = np.asarray(p_i, float), np.asarray(p_j, float)
    separation = np.linalg.norm(p_i - p_j)
    if separation == 0.0:
        raise ValueError("nodes i and j coincide: a squeeze needs two distinct contact points")
    direction: npt.NDArray[np.float64] = np.concatenate([p_j - p_i, p_i - p_j]) / (np.sqrt(2.0) * separation)
    return direction


def stable_squeeze(red: ContactReduction, i: int, j: int) -> SqueezeResult:
    """The squeeze ρû minimising the potential energy Π = −½ δ̄ᵀCδ̄ (3.13) among squeezes of size ρ."""
    blocks = red.blocks(np.array([i, j]))
    u = stable_squeeze_direction(red.nodes[i], red.nodes[j])
    energy = 1.0 / (2.0 * (u @ blocks.A @ u))
    forces = (blocks.C @ u).reshape(2, red.dimension)
    return SqueezeResult("stable", (int(i), int(j)), u, float(energy), forces)


def pure_squeeze(red: ContactReduction, i: int, j: int) -> SqueezeResult:
    """The squeeze ρv̂, v̂ = Aû/‖Aû‖ ∈ col(AC), whose displacement field has no rigid-body part (3.17)."""
    blocks = red.blocks(np.array([i, j]))
    u = stable_squeeze_direction(red.nodes[i], red.nodes[j])
    Au = blocks.A @ u
    v = Au / np.linalg.norm(Au)
    energy = (u @ Au) / (2.0 * (Au @ Au))
    forces = (blocks.C @ v).reshape(2, red.dimension)
    return SqueezeResult("pure", (int(i), int(j)), v, float(energy), forces)
