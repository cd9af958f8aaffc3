"""The condensed slip system of the solid engine's sliders and the friction cone's exit parameter."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from solver.contact.tolerances import TOLERANCES


@dataclass(frozen=True)
class _SlipLayout:
    """Where the equations and unknowns of `_Interval.slip_system` sit, for `_solve_slip_system`.

    local_rows: (f, 4) a frictional slider's own equations (its two slip rows, ŝ·n̂ and |ŝ|), which
    involve only its own unknowns, local_cols: (f, 6) (its ξ, γ and ŝ); global_rows: the friction
    rows (2f) and the frictionless sliders' rows (2g), coupled through the forces; free_cols: (2g,)
    the frictionless sliders' ξ.
    """

    local_rows: np.ndarray
    local_cols: np.ndarray
    global_rows: np.ndarray
    free_cols: np.ndarray


def _slip_layout(p: int, frictional: np.ndarray, frictionless: np.ndarray) -> _SlipLayout:
    """The layout of the slip system of p sliders, `frictional` and `frictionless` their positions among them."""
    q, k = len(frictional), np.arange(len(frictional))
    pair = np.arange(2)
    return _SlipLayout(
        local_rows=np.column_stack([2 * frictional, 2 * frictional + 1, 2 * p + 2 * q + k, 2 * p + 3 * q + k]).astype(np.int64),
        local_cols=np.column_stack([2 * frictional, 2 * frictional + 1, 2 * p + k, 2 * p + q + 3 * k[:, None] + np.arange(3)]).astype(
            np.int64
        ),
        global_rows=np.concatenate([(2 * p + 2 * k[:, None] + pair).ravel(), (2 * frictionless[:, None] + pair).ravel()]).astype(np.int64),
        free_cols=(2 * frictionless[:, None] + pair).ravel().astype(np.int64),
    )


def _solve_slip_system(layout: _SlipLayout, jacobian: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x with J x = rhs for J of the slip system's structure, by condensing each frictional slider's
    four own equations: its six unknowns are a particular solution plus its equations' two-dimensional
    null space (an SVD of its 4×6 block), which leaves a system of two unknowns per slider (2p instead
    of 2p + 4f: 27 times fewer operations in the factorisation with every slider frictional). Falls
    back to the full system where a slider's block is rank-deficient."""
    q = len(layout.local_rows)
    if q == 0:
        return np.linalg.solve(jacobian, rhs)
    rows, cols = layout.local_rows, layout.local_cols
    U, S, Vt = np.linalg.svd(jacobian[rows[:, :, None], cols[:, None, :]])  # (q, 4, 4), (q, 4), (q, 6, 6)
    if not S[:, -1].min() > TOLERANCES.null_rank * S[:, 0].max():
        return np.linalg.solve(jacobian, rhs)
    x = np.zeros(len(rhs))
    x[cols] = np.einsum("qji,qj->qi", Vt[:, :4, :], np.einsum("qij,qi->qj", U, rhs[rows]) / S)
    null = Vt[:, 4:, :]  # (q, 2, 6): each slider's null vectors
    coupled = jacobian[layout.global_rows]
    condensed = np.concatenate(
        [np.einsum("gqc,qac->gqa", coupled[:, cols], null).reshape(len(layout.global_rows), 2 * q), coupled[:, layout.free_cols]],
        axis=1,
    )
    amounts = np.linalg.solve(condensed, rhs[layout.global_rows] - coupled @ x)
    x[cols] += np.einsum("qa,qac->qc", amounts[: 2 * q].reshape(q, 2), null)
    x[layout.free_cols] = amounts[2 * q :]
    return x


def _cone_exit(mu: float, f_n: float, df_n: float, f_t: np.ndarray, df_t: np.ndarray) -> float | None:
    """First s > 0 with μ(f_n + s df_n) = |f_t + s df_t| and f_n + s df_n > 0, starting inside the cone."""
    a = mu * mu * df_n * df_n - df_t @ df_t
    b = 2.0 * (mu * mu * f_n * df_n - f_t @ df_t)
    c = mu * mu * f_n * f_n - f_t @ f_t
    if not (f_n > 0 and c > 0):
        return None
    if abs(a) <= 1e-14 * max(abs(b), abs(c), TOLERANCES.scale_floor):
        candidates = [-c / b] if b < 0 else []
    else:
        discriminant = b * b - 4.0 * a * c
        if discriminant < 0:
            return None
        root = np.sqrt(discriminant)
        q = -0.5 * (b + np.copysign(root, b))
        candidates = [q / a, c / q] if q != 0 else [-b / (2 * a)]
    valid = [s for s in candidates if s > 0 and f_n + s * df_n > 0]
    return min(valid) if valid else None
