"""Deferred displacement fields (5.6): a state's field kept as its recipe and evaluated, many at once, on first use."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from solver.arrays import FloatArray, IntArray
from solver.reduced import ContactReduction


class DeferredField:
    """The displacement field Δ = K⁺[:, c] f̄ + λD + Q b of a state (5.6), evaluated once, when first
    asked for (`evaluate`) or together with others (`evaluate_fields`).

    dofs: (3m,) contact DOFs; forces: (3m,) N; modes: (r,) rigid-mode coefficients b; load_factor: λ;
    deflection: D = K⁺L (3n,), m. The recipe is immutable; the one value it evaluates to is kept
    (read-only) so that the frozen state holding it never changes.
    """

    __slots__ = ("reduction", "dofs", "forces", "modes", "load_factor", "deflection", "_value")

    def __init__(
        self,
        reduction: ContactReduction,
        dofs: IntArray,
        forces: FloatArray,
        modes: FloatArray,
        load_factor: float,
        deflection: FloatArray,
    ) -> None:
        self.reduction = reduction
        self.dofs = dofs
        self.forces = forces
        self.modes = modes
        self.load_factor = load_factor
        self.deflection = deflection
        self._value: FloatArray | None = None

    @property
    def evaluated(self) -> bool:
        return self._value is not None

    def evaluate(self) -> FloatArray:
        """(n, 3) displacement field, metres (read-only)."""
        if self._value is None:
            evaluate_fields([self])
        assert self._value is not None
        return self._value


def evaluate_fields(fields: Sequence[DeferredField], batch: int = 64) -> list[FloatArray]:
    """Evaluate deferred fields over one reduction together, in blocked products with the cached K⁺
    columns of `batch` fields at a time (bounded temporary memory); (n, 3) each, read-only."""
    pending = [f for f in dict.fromkeys(fields) if not f.evaluated]
    for start in range(0, len(pending), batch):
        group = pending[start : start + batch]
        red = group[0].reduction
        compliant = red.apply_flexibility_batch([f.dofs for f in group], [f.forces for f in group])
        modes = red.rigid_modes @ np.column_stack([f.modes for f in group])
        for k, f in enumerate(group):
            array = (compliant[:, k] + f.load_factor * f.deflection + modes[:, k]).reshape(-1, 3)
            array.setflags(write=False)
            f._value = array
    return [f.evaluate() for f in fields]
