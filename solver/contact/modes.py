"""Linear complementarity problems: find z ≥ 0 with w = M z + q ≥ 0 and zᵀw = 0.

Used by the 3D event engine to choose consistent stick/slip modes for the rate problem at an
instant where several contact nodes are on their friction cones at once (`solver.contact.solid`):
z are slip rates, w the rates of the cone functions of the nodes that stick.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from solver.arrays import FloatArray, IntArray
from solver.contact.engine import EventLabel, NonConvergenceError
from solver.contact.solid_interval import _Interval, _Snapshot, _state_at
from solver.contact.tolerances import TOLERANCES

PIVOT_TOLERANCE = 1e-12
"""Lemke's method: a column entry below this fraction of the problem's scale is not a pivot, and ratios
within this fraction of the best are ties (broken lexicographically): round-off in a problem scaled to 1."""


class ComplementarityError(ValueError):
    """Lemke's method ended on a secondary ray: no solution was found (M is not a P-matrix here)."""


def solve_lcp(M: FloatArray, q: FloatArray, max_pivots: int | None = None) -> FloatArray:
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
    scale = max(np.abs(M).max(), np.abs(q).max(), np.finfo(float).tiny)
    for _ in range(max_pivots or 50 * n):
        _pivot(tableau, row, entering)
        leaving = basis[row]
        basis[row] = entering
        if leaving == 2 * n:
            break
        entering = leaving + n if leaving < n else leaving - n
        column = tableau[:, entering]
        candidates = np.flatnonzero(column > PIVOT_TOLERANCE * scale)
        if not len(candidates):
            raise ComplementarityError("Lemke's method ended on a secondary ray (no complementary solution found)")
        row = _lexicographic_ratio(tableau, candidates, column, n)
    else:
        raise ComplementarityError(f"Lemke's method did not finish in {max_pivots or 50 * n} pivots")
    solution = np.zeros(2 * n + 1)
    solution[basis] = tableau[:, -1]
    return np.maximum(solution[n : 2 * n], 0.0)


def _pivot(tableau: FloatArray, row: int, column: int) -> None:
    tableau[row] /= tableau[row, column]
    factors = tableau[:, column].copy()
    factors[row] = 0.0
    tableau -= np.outer(factors, tableau[row])


def _lexicographic_ratio(tableau: FloatArray, candidates: IntArray, column: FloatArray, n: int) -> int:
    """Row of the minimum ratio q_i / column_i among `candidates`, ties broken on the w-columns (lexicographic rule)."""
    ratios = tableau[candidates, -1] / column[candidates]
    best = ratios.min()
    tied = candidates[ratios <= best + PIVOT_TOLERANCE * max(abs(best), 1.0)]
    for k in range(n):
        if len(tied) == 1:
            break
        values = tableau[tied, k] / column[tied]
        tied = tied[values <= values.min() + PIVOT_TOLERANCE * max(abs(values.min()), 1.0)]
    return int(tied[0])


def _friction_modes(interval: _Interval, snap: _Snapshot, on_cone: IntArray) -> list[EventLabel]:
    """Consistent stick/slip modes at this instant for the sliders and the sticking nodes on their cones.

    Every such node t may slide along its slip direction ŝ_t (a slider keeps its own; a sticking
    node takes −f⊥/|f⊥|, as at an onset) at a rate z_t ≥ 0; frictionless sliders move freely with
    no tangential force (bilateral, eliminated). The rates of the cone functions
    w_t = d(μ f_n − |f⊥|)/dρ = μ(n̂·ḟ + f·dn̂) + ŝ·ḟ − f_n ŝ·dn̂ are affine in z, w = M z + q: the
    linear complementarity problem z ≥ 0, w ≥ 0, zᵀw = 0 (slide with z > 0 staying on the cone, or
    stick with the cone function not decreasing), solved by Lemke's method. Returns the
    transitions (C, D).
    """
    problem, state = interval.problem, _state_at(interval, snap)
    dofs, basis = state.slip_dofs.copy(), state.slip_basis.copy()
    for t in on_cone:
        basis[t] = problem.bodies[int(state.body[t])].shape.tangent_basis(state.relative[t][None])[0]
        dofs[t] = 1
    trial = _Interval(problem, replace(state, slip_dofs=dofs, slip_basis=basis), interval.velocities, interval.load_rate, interval.config)
    trial.force_scale, trial.length = interval.force_scale, interval.length
    directions = trial.onset_directions(snap.forces, snap.normals)
    directions[interval.frictional] = snap.directions[interval.frictional]
    rows, free = trial.frictional, trial.frictionless
    _, normals, tangents, normal_derivatives = trial.geometry(snap.rho, np.zeros((trial.m, 2)))
    m = trial.m
    stiffness = trial.blocks.C.reshape(m, 3, m, 3)
    # Unknown rates y = (z of the frictional candidates, ξ̇ of the frictionless sliders): per unit
    # of each, the force rates on every contact node (m, 3, k) and the normal rates of its own node.
    velocity = np.concatenate([directions[rows], tangents[free].reshape(-1, 3)]).reshape(-1, 3)
    owner = np.concatenate([rows, np.repeat(free, 2)]).astype(np.int64)
    own_xi = np.concatenate([np.einsum("tci,ti->tc", basis[rows], directions[rows]), np.tile(np.eye(2), (len(free), 1))])
    force_columns = np.einsum("aijk,jk->aij", stiffness[:, :, owner, :], velocity)
    normal_columns = np.einsum("jc,jci->ji", own_xi, normal_derivatives[owner])  # (k, 3) on node owner[j]
    f, n, f_rate = snap.forces, normals, trial.base_force_rates
    f_n = np.einsum("ij,ij->i", f, n)
    # w_t per unit of y_j: (μn̂ + ŝ)·ḟ on every row, and on y_j's own node (μf − f_n ŝ)·dn̂.
    weights = trial.mu[rows, None] * n[rows] + directions[rows]
    W = np.einsum("ti,tij->tj", weights, force_columns[rows])
    w0 = np.einsum("ti,ti->t", weights, f_rate[rows])
    own = (owner[None, :] == rows[:, None]) * np.einsum(
        "ti,ji->tj", trial.mu[rows, None] * f[rows] - f_n[rows, None] * directions[rows], normal_columns
    )
    W += own
    # frictionless rows (t, a): t̂_a·(ḟ − f_n dn̂ on its own node) = 0
    E = np.einsum("tai,tij->taj", tangents[free], force_columns[free])
    E -= (owner[None, None, :] == free[:, None, None]) * f_n[free, None, None] * np.einsum("tai,ji->taj", tangents[free], normal_columns)
    E = E.reshape(2 * len(free), len(owner))
    e0 = np.einsum("tai,ti->ta", tangents[free], f_rate[free]).ravel()
    q_count = len(rows)
    M, q = W[:, :q_count], w0
    if len(free):
        coupling = np.linalg.solve(E[:, q_count:], np.column_stack([E[:, :q_count], e0]))
        M = M - W[:, q_count:] @ coupling[:, :-1]
        q = q - W[:, q_count:] @ coupling[:, -1]
    scale = trial.force_scale
    try:
        sliding = solve_lcp(M / scale, q / scale) * trial.length / trial.size > TOLERANCES.rate
    except ComplementarityError:
        # A slider's own cone function can fall as it slides over a curved tip under a large nodal
        # force (the tip's normal turns toward the slip by dz/r: −(1 + μ²) f_n/r per unit slip,
        # against the contact stiffness): M is then no P-matrix and may admit no quasi-static rate.
        worst = int(state.nodes[rows[int(np.argmin(np.diag(M)))]])
        raise NonConvergenceError(
            f"no consistent stick/slip modes for the nodes on their friction cones at parameter {snap.rho:.12g} "
            f"(nodes {sorted(int(n) for n in state.nodes[rows])}): the rate problem has no solution "
            f"(sliding softens node {worst}: a finer mesh carries less force per node)",
            node=worst,
            event="C",
        ) from None
    hit: list[EventLabel] = []
    for t, slides in zip(rows, sliding):
        node, body = int(state.nodes[t]), int(state.body[t])
        if state.slip_dofs[t] == 0 and slides:
            hit.append(("C", node, body))
        elif state.slip_dofs[t] == 1 and not slides:
            hit.append(("D", node, body))
    return hit
