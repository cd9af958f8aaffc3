"""Lemke's method for linear complementarity problems (the rate problem of coupled stick/slip modes)."""

import itertools

import numpy as np
import pytest

from solver.contact.modes import ComplementarityError, solve_lcp


def all_solutions(M, q):
    """Every solution of LCP(M, q) by enumerating the complementary supports."""
    n, found = len(q), []
    for k in range(n + 1):
        for support in map(list, itertools.combinations(range(n), k)):
            z = np.zeros(n)
            if support:
                try:
                    z[support] = np.linalg.solve(M[np.ix_(support, support)], -q[support])
                except np.linalg.LinAlgError:
                    continue
            if z.min() >= -1e-10 and (M @ z + q).min() >= -1e-10:
                found.append(z)
    return found


def test_p_matrices_give_the_unique_solution():
    """M with a positive definite symmetric part is a P-matrix: one solution, found, complementary."""
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(300):
        n = int(rng.integers(1, 7))
        A = rng.normal(size=(n, n))
        M = A @ A.T + 0.1 * np.eye(n) + 0.7 * rng.normal(size=(n, n))
        if np.linalg.eigvalsh(M + M.T).min() <= 0:
            continue
        q = rng.normal(size=n)
        z = solve_lcp(M, q)
        w = M @ z + q
        assert z.min() >= 0 and w.min() >= -1e-10 and abs(z @ w) <= 1e-10
        (reference,) = all_solutions(M, q)
        np.testing.assert_allclose(z, reference, atol=1e-10)
        checked += 1
    assert checked > 100


def test_nonnegative_q_needs_no_slip_and_degenerate_ties_still_solve():
    assert np.all(solve_lcp(np.eye(3), np.array([0.0, 1.0, 2.0])) == 0)
    M, q = np.array([[1.0, 2.0], [2.0, 1.0]]), np.array([-1.0, -1.0])  # not P: three solutions
    z = solve_lcp(M, q)
    assert any(np.allclose(z, s) for s in all_solutions(M, q))


def test_no_solution_is_reported():
    with pytest.raises(ComplementarityError, match="secondary ray"):
        solve_lcp(np.array([[-1.0]]), np.array([-1.0]))
    with pytest.raises(ValueError, match="shape"):
        solve_lcp(np.eye(2), np.ones(3))
