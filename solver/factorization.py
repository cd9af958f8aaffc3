"""Sparse symmetric positive definite factorisations behind one small interface.

`factorize(matrix, backend)` returns a `solve(rhs)` callable. Backends are values:
- "cholmod": supernodal Cholesky from SuiteSparse (scikit-sparse 0.4.x); the fast default;
- "superlu": scipy's SuperLU in symmetric mode; always available, slower (fill grows faster);
- "auto": cholmod when importable, else superlu.
"""

from __future__ import annotations

import importlib.util
import logging
from typing import Callable, Literal

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

log = logging.getLogger(__name__)

Backend = Literal["auto", "cholmod", "superlu"]
Solve = Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]]


def cholmod_available() -> bool:
    return importlib.util.find_spec("sksparse") is not None


def resolve_backend(backend: Backend) -> Literal["cholmod", "superlu"]:
    if backend == "auto":
        return "cholmod" if cholmod_available() else "superlu"
    if backend not in ("cholmod", "superlu"):
        raise ValueError(f"factorization backend must be 'auto', 'cholmod' or 'superlu', got {backend!r}")
    if backend == "cholmod" and not cholmod_available():
        raise ValueError("factorization backend 'cholmod' needs scikit-sparse (pip install 'softgrasp[cholmod]')")
    return backend


def factorize(matrix: sp.spmatrix, backend: Backend = "auto") -> Solve:
    """Factor a sparse symmetric positive definite matrix once; return `solve(rhs (N,) or (N, k))`."""
    chosen = resolve_backend(backend)
    matrix = sp.csc_matrix(matrix)
    log.debug("factorising %d x %d (nnz %d) with %s", *matrix.shape, matrix.nnz, chosen)
    if chosen == "cholmod":
        from sksparse.cholmod import CholmodNotPositiveDefiniteError, cholesky

        try:
            factor = cholesky(matrix)
        except CholmodNotPositiveDefiniteError as error:
            raise np.linalg.LinAlgError(f"stiffness is not positive definite after grounding: {error}") from error
        return lambda rhs: factor(np.asarray(rhs, dtype=float))
    lu = spla.splu(
        matrix,
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )
    return lambda rhs: lu.solve(np.asarray(rhs, dtype=float))
