"""Linear complementarity problems: find z ≥ 0 with w = M z + q ≥ 0 and zᵀw = 0.

Used by the 3D event engine to choose consistent stick/slip modes for the rate problem at an
instant where several contact nodes are on their friction cones at once (`solver.events3d`):
z are slip rates, w the rates of the cone functions of the nodes that stick.
"""

from __future__ import annotations

import numpy as np


class ComplementarityError(ValueError):
    """Lemke's method ended on a secondary ray: no solution was found (M is not a P-matrix here)."""


def solve_lcp(M: np.ndarray, q: np.ndarray, max_pivots: int | None = None) -> np.ndarray:
    """Lemke's complementary pivoting with the covering vector 1 (Cottle, Pang & Stone, §4.4).

    M: (n, n), any real matrix; q: (n,). Returns z (n,) with z ≥ 0, M z + q ≥ 0, zᵀ(Mz + q) = 0
    up to round-off. For a P-matrix the solution exists, is unique and is always found. Ties in
    the ratio test are broken lexicographically (no cycling on degenerate problems). Raises
    ComplementarityError on ray termination or after `max_pivots` (default 50·n) pivots.
    """
    M = np.asarray(M, dtype=float)
    q = np.asarray(q, dtype=float)
    n = len(q)
    if M.shape != (n, n):
        raise ValueError(f"M must have shape ({n}, {n}), got {M.shape}")
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(q))):
        raise ValueError("M and q must be finite")
    if n == 0 or q.min() >= 0:
        return np.zeros(n)
    # Tableau rows: w − M z − 1 z₀ = q, columns [w (n), z (n), z₀, q]; variables 0..n−1 are w, n..2n−1 are z, 2n is z₀.
    tableau = np.hstack([np.eye(n), -M, -np.ones((n, 1)), q[:, None]])
    basis = list(range(n))
    row = int(np.argmin(q))
    entering = 2 * n
    scale = max(np.abs(M).max(), np.abs(q).max(), 1e-300)
    for _ in range(max_pivots or 50 * n):
        _pivot(tableau, row, entering)
        leaving = basis[row]
        basis[row] = entering
        if leaving == 2 * n:
            break
        entering = leaving + n if leaving < n else leaving - n
        column = tableau[:, entering]
        candidates = np.flatnonzero(column > 1e-12 * scale)
        if not len(candidates):
            raise ComplementarityError("Lemke's method ended on a secondary ray (no complementary solution found)")
        row = _lexicographic_ratio(tableau, candidates, column, n)
    else:
        raise ComplementarityError(f"Lemke's method did not finish in {max_pivots or 50 * n} pivots")
    solution = np.zeros(2 * n + 1)
    solution[basis] = tableau[:, -1]
    return np.maximum(solution[n : 2 * n], 0.0)


def _pivot(tableau: np.ndarray, row: int, column: int) -> None:
    tableau[row] /= tableau[row, column]
    factors = tableau[:, column].copy()
    factors[row] = 0.0
    tableau -= np.outer(factors, tableau[row])


def _lexicographic_ratio(tableau: np.ndarray, candidates: np.ndarray, column: np.ndarray, n: int) -> int:
    """Row of the minimum ratio q_i / column_i among `candidates`, ties broken on the w-columns (lexicographic rule)."""
    ratios = tableau[candidates, -1] / column[candidates]
    best = ratios.min()
    tied = candidates[ratios <= best + 1e-12 * max(abs(best), 1.0)]
    for k in range(n):
        if len(tied) == 1:
            break
        values = tableau[tied, k] / column[tied]
        tied = tied[values <= values.min() + 1e-12 * max(abs(values.min()), 1.0)]
    return int(tied[0])
