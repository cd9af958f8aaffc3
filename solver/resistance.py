"""Resisting an adversary finger with minimum work (thesis Chapter 4).

`optimal_resistance` covers fixed point contacts (§4.1, eqs. 4.1–4.8) and fixed segment contacts
(§4.2, eqs. 4.9–4.11): every node of I moves by d1, of J by d2, of K by the adversary's a, and
the work W_F = ½ (d̄_F)ᵀ C δ̄ (4.2) done by F1 and F2 is minimised over (d1, d2) subject to

- stable resistance: δ̄ ∈ col(C), i.e. Bᵀδ̄ = 0 (4.3)–(4.4), (4.10)–(4.11);
- pure resistance:   δ̄ ∈ col(AC) = null(Eᵀ), no rigid-body part in the field (§4.1.2).

Both are a quadratic in (d1, d2) under r linear equality constraints, solved exactly by the
null-space method; the thesis' τ/η parametrisation (4.5)–(4.7) is the 2D special case.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from solver.reduced import ContactReduction

ResistanceKind = Literal["stable", "pure"]


@dataclass(frozen=True)
class ResistanceResult:
    """Optimal translations of F1, F2 against the adversary's translation a.

    kind: "stable" or "pure"
    resistible: False where no translation of F1, F2 meets the constraint (rank-deficient, §4.1.2);
        then d1, d2, forces and the works are None.
    d1, d2: (d,) translations of F1 and F2, metres
    work: W_F of (4.2), joules; work_per_finger: (2,) the shares of F1 and F2
    forces: (m, d) contact forces on the nodes of I, J, K in that order, newtons
    contact_nodes: (m,) the node ids I + J + K
    """

    kind: str
    resistible: bool
    contact_nodes: npt.NDArray[np.int64]
    d1: npt.NDArray[np.float64] | None
    d2: npt.NDArray[np.float64] | None
    work: float | None
    work_per_finger: npt.NDArray[np.float64] | None
    forces: npt.NDArray[np.float64] | None


def finger_selection(sizes: tuple[int, ...], dimension: int) -> npt.NDArray[np.float64]:
    """(d·Σsizes, d·len(sizes)) 0/1 matrix copying each finger's translation to each of its nodes (4.9)."""
    rows = []
    for finger, size in enumerate(sizes):
        block = np.zeros((size * dimension, len(sizes) * dimension))
        block[:, finger * dimension : (finger + 1) * dimension] = np.tile(np.eye(dimension), (size, 1))
        rows.append(block)
    return np.vstack(rows)


def optimal_resistance(
    red: ContactReduction,
    I: list[int],
    J: list[int],
    K: list[int],
    a: npt.NDArray[np.float64],
    kind: ResistanceKind = "stable",
) -> ResistanceResult:
    """Minimum-work translations d1 (F1 on nodes I) and d2 (F2 on nodes J) against a (adversary on K).

    a: (d,) adversary translation, metres. Raises ValueError for empty or overlapping sets or a
    non-finite a; an adversary that cannot be resisted gives `resistible=False`.
    """
    if kind not in ("stable", "pure"):
        raise ValueError(f"kind must be 'stable' or 'pure', got {kind!r}")
    d = red.dimension
    a = np.asarray(a, dtype=float)
    if a.shape != (d,) or not np.all(np.isfinite(a)):
        raise ValueError(f"a must be a finite vector of length {d}, got {a!r}")
    for name, finger_nodes in (("I", I), ("J", J), ("K", K)):
        if len(finger_nodes) == 0:
            raise ValueError(f"{name}: each finger needs at least one contact node")
    nodes = np.concatenate([np.asarray(I), np.asarray(J), np.asarray(K)]).astype(np.int64)
    blocks = red.blocks(nodes)  # validates ids and repeats across the three sets
    selection = finger_selection((len(I), len(J), len(K)), d)
    S, T = selection[:, : 2 * d], selection[:, 2 * d :]
    constraint_basis = blocks.B if kind == "stable" else blocks.E
    G = constraint_basis.T @ S
    h = -constraint_basis.T @ (T @ a)
    x_particular = np.linalg.lstsq(G, h, rcond=None)[0]
    scale = np.linalg.norm(G) * np.linalg.norm(x_particular) + np.linalg.norm(h)
    if np.linalg.norm(G @ x_particular - h) > 1e-9 * max(scale, np.finfo(float).tiny):
        return ResistanceResult(kind, False, nodes, None, None, None, None, None)
    H = S.T @ blocks.C @ S
    g = 0.5 * S.T @ (blocks.C @ (T @ a))
    null_basis = _null_space(G)
    if null_basis.shape[1]:
        reduced_hessian = null_basis.T @ H @ null_basis
        reduced_gradient = null_basis.T @ (H @ x_particular + g)
        z = np.linalg.lstsq(reduced_hessian, -reduced_gradient, rcond=None)[0]
        if np.linalg.norm(reduced_hessian @ z + reduced_gradient) > 1e-8 * (
            np.linalg.norm(reduced_hessian) * np.linalg.norm(z) + np.linalg.norm(reduced_gradient) + 1e-300
        ):
            raise ValueError("the work is unbounded below on the feasible set: degenerate contact geometry")
        x = x_particular + null_basis @ z
    else:
        x = x_particular
    delta = S @ x + T @ a
    forces = blocks.C @ delta
    finger_forces = S.T @ forces  # (2d,): total force on the nodes of I, then of J
    work_per_finger = 0.5 * np.array([x[:d] @ finger_forces[:d], x[d:] @ finger_forces[d:]])
    return ResistanceResult(
        kind=kind,
        resistible=True,
        contact_nodes=nodes,
        d1=x[:d],
        d2=x[d:],
        work=float(work_per_finger.sum()),
        work_per_finger=work_per_finger,
        forces=forces.reshape(len(nodes), d),
    )


def resistance_work(
    red: ContactReduction,
    I: list[int],
    J: list[int],
    K: list[int],
    d1: npt.NDArray[np.float64],
    d2: npt.NDArray[np.float64],
    a: npt.ArrayLike,
) -> float:
    """W_F of (4.2)/(4.9) for given translations d1, d2, a (metres): ½ (d̄_F)ᵀ C δ̄, joules."""
    d = red.dimension
    nodes = np.concatenate([np.asarray(I), np.asarray(J), np.asarray(K)]).astype(np.int64)
    C = red.reduced_stiffness(nodes)
    selection = finger_selection((len(I), len(J), len(K)), d)
    fingers = selection[:, : 2 * d] @ np.concatenate([d1, d2])
    return float(0.5 * fingers @ C @ (fingers + selection[:, 2 * d :] @ np.asarray(a, float)))


def _null_space(matrix: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    _, singular, vt = np.linalg.svd(matrix)
    rank = int(np.sum(singular > 1e-10 * singular[0])) if singular.size and singular[0] > 0 else 0
    return vt[rank:].T
