"""Deferred displacement fields (5.6): a state's field kept as its recipe and evaluated, many at once, on first use."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from solver.reduced import ContactReduction


@dataclass(frozen=True, eq=False)
class DeferredField:
    """The displacement field Δ = K⁺[:, c] f̄ + λD + Q b of a state (5.6), not yet evaluated.

    dofs: (3m,) contact DOFs; forces: (3m,) N; modes: (r,) rigid-mode coefficients b; load_factor: λ.
    """

    reduction: ContactReduction
    dofs: np.ndarray
    forces: np.ndarray
    modes: np.ndarray
    load_factor: float
    deflection: np.ndarray

    def evaluate(self) -> np.ndarray:
        return evaluate_fields([self])[0]


def evaluate_fields(fields: Sequence[DeferredField]) -> list[np.ndarray]:
    """Evaluate deferred fields over one reduction together (blocked products with the cached columns), (n, 3) each."""
    if not fields:
        return []
    red = fields[0].reduction
    compliant = red.apply_flexibility_batch([f.dofs for f in fields], [f.forces for f in fields])
    modes = red.rigid_modes @ np.column_stack([f.modes for f in fields])
    out = []
    for k, f in enumerate(fields):
        array = (compliant[:, k] + f.load_factor * f.deflection + modes[:, k]).reshape(-1, 3)
        array.setflags(write=False)
        out.append(array)
    return out
