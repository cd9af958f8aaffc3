"""The solid engine's slip system: the sliders' equations and their Jacobian, the condensed solve, the friction cone's exit."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from solver.arrays import FloatArray, IntArray
from solver.contact.tolerances import TOLERANCES

if TYPE_CHECKING:
    from solver.contact.solid_interval import _Interval


@dataclass(frozen=True)
class _SlipLayout:
    """Where the equations and unknowns of `slip_system` sit, for `_solve_slip_system`.

    local_rows: (f, 4) a frictional slider's own equations (its two slip rows, ŝ·n̂ and |ŝ|), which
    involve only its own unknowns, local_cols: (f, 6) (its ξ, γ and ŝ); global_rows: the friction
    rows (2f) and the frictionless sliders' rows (2g), coupled through the forces; free_cols: (2g,)
    the frictionless sliders' ξ.
    """

    local_rows: IntArray
    local_cols: IntArray
    global_rows: IntArray
    free_cols: IntArray


SlipGeometry = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]
"""The geometry and forces at a step's unknowns: positions (m, 3), normals (m, 3), dposition/dξ (m, 2, 3),
dnormal/dξ (m, 2, 3), forces (m, 3)."""


def _slip_layout(p: int, frictional: IntArray, frictionless: IntArray) -> _SlipLayout:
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


@dataclass(frozen=True, eq=False)
class SlipJacobian:
    """∂R/∂x of `slip_system` by its blocks, laid out by `_SlipLayout` (every other entry is zero).

    local: (f, 4, 6) each frictional slider's own equations over its own unknowns (`local_rows`,
    `local_cols`); coupled: (2p, 2p) the coupled rows (`global_rows`: the friction rows, two per
    frictional slider, then the frictionless sliders' two rows each) over every slider's ξ; own:
    (f, 2, 4) each frictional slider's friction rows over its own γ and ŝ.
    """

    layout: _SlipLayout
    local: FloatArray
    coupled: FloatArray
    own: FloatArray

    def dense(self) -> FloatArray:
        """The whole matrix, (2p + 4f) square."""
        layout, p2 = self.layout, self.coupled.shape[1]
        size = p2 + 4 * len(self.local)
        matrix = np.zeros((size, size))
        matrix[layout.local_rows[:, :, None], layout.local_cols[:, None, :]] = self.local
        matrix[layout.global_rows[:, None], np.arange(p2)] = self.coupled
        friction_rows = layout.global_rows[: 2 * len(self.local)].reshape(-1, 2)
        matrix[friction_rows[:, :, None], layout.local_cols[:, None, 2:]] = self.own
        return matrix


def _solve_slip_system(layout: _SlipLayout, jacobian: SlipJacobian, rhs: FloatArray) -> FloatArray:
    """x with J x = rhs for the slip system's J, by condensing each frictional slider's four own
    equations: its six unknowns are a particular solution plus its equations' two-dimensional
    null space (a QR factorisation of its 4×6 block's transpose), which leaves a system of two
    unknowns per slider (2p instead of 2p + 4f: 27 times fewer operations in the factorisation
    with every slider frictional), assembled from the blocks without forming J. Falls back to
    the full system where a slider's block is rank-deficient."""
    # numpy's stubs type linalg.solve of float64 arrays as floating (it is float64).
    q = len(layout.local_rows)
    coupled = jacobian.coupled
    p2 = coupled.shape[1]
    if q == 0:
        x = np.zeros(len(rhs))
        x[:p2] = np.linalg.solve(coupled, rhs[layout.global_rows])
        return x
    rows, cols = layout.local_rows, layout.local_cols
    # Aᵀ = QR for each slider's 4×6 block A: Q's last two columns span A's null space, and
    # x = Q₁R⁻ᵀr solves A x = r (three times cheaper than the SVD for the same two spaces).
    Q, R = np.linalg.qr(np.transpose(jacobian.local, (0, 2, 1)), mode="complete")  # (q, 6, 6), (q, 6, 4)
    diagonal = np.abs(np.diagonal(R[:, :4, :], axis1=1, axis2=2))
    if not diagonal.min() > TOLERANCES.null_rank * diagonal.max():
        return np.linalg.solve(jacobian.dense(), rhs)  # type: ignore[return-value]
    particular = np.matmul(Q[:, :, :4], np.linalg.solve(np.transpose(R[:, :4, :], (0, 2, 1)), rhs[rows][:, :, None]))[:, :, 0]
    null = Q[:, :, 4:]  # (q, 6, 2): each slider's null vectors
    x = np.zeros(len(rhs))
    x[cols] = particular
    remaining = rhs[layout.global_rows] - coupled @ x[:p2]
    remaining[: 2 * q] -= np.matmul(jacobian.own, particular[:, 2:, None]).ravel()
    # A frictional slider's two condensed columns: the coupled rows on its ξ times its null
    # vectors' ξ part, plus its own friction rows on its γ and ŝ times theirs.
    frictional = np.matmul(np.transpose(coupled[:, cols[:, :2]], (1, 0, 2)), null[:, :2, :])  # (q, 2p, 2)
    k = np.arange(q)
    frictional[k[:, None], 2 * k[:, None] + np.arange(2), :] += np.matmul(jacobian.own, null[:, 2:, :])
    condensed = np.concatenate([np.transpose(frictional, (1, 0, 2)).reshape(len(remaining), 2 * q), coupled[:, layout.free_cols]], axis=1)
    amounts = np.linalg.solve(condensed, remaining)
    x[cols] += np.matmul(null, amounts[: 2 * q].reshape(q, 2, 1))[:, :, 0]
    x[layout.free_cols] = amounts[2 * q :]
    return x


def _cone_exit(mu: float, f_n: float, df_n: float, f_t: FloatArray, df_t: FloatArray) -> float | None:
    """First s > 0 with μ(f_n + s df_n) = |f_t + s df_t| and f_n + s df_n > 0, starting inside the cone."""
    # f_t, df_t are (3,): their dot products are scalars, which numpy's stubs type as arrays (hence a, b, c).
    a = mu * mu * df_n * df_n - df_t @ df_t
    b = 2.0 * (mu * mu * f_n * df_n - f_t @ df_t)
    c = mu * mu * f_n * f_n - f_t @ f_t
    if not (f_n > 0 and c > 0):
        return None
    if abs(a) <= 1e-14 * max(abs(b), abs(c), TOLERANCES.scale_floor):  # type: ignore[operator]
        candidates = [-c / b] if b < 0 else []
    else:
        discriminant = b * b - 4.0 * a * c
        if discriminant < 0:
            return None
        root = np.sqrt(discriminant)
        q = -0.5 * (b + np.copysign(root, b))
        candidates = [q / a, c / q] if q != 0 else [-b / (2 * a)]
    valid = [s for s in candidates if s > 0 and f_n + s * df_n > 0]
    return min(valid) if valid else None  # type: ignore[return-value]


def slip_system(
    interval: _Interval, rho: float, coordinates: FloatArray, slips: FloatArray, directions: FloatArray, base: FloatArray
) -> tuple[SlipGeometry, FloatArray, SlipJacobian, FloatArray]:
    """The slip equations of a step from body-relative positions `base` (m, 3) to ρ: the geometry
    and forces at the unknowns x = (ξ of the p sliders, two each; then the slip γ and the unit
    slip direction ŝ (3) of the f frictional ones), the residual R, ∂R/∂x (by blocks) and ∂R/∂ρ
    (per force scale or per solid size).

    A frictionless slider: f·∂q/∂ξ = 0 (two rows). A frictional slider, the circular cone with
    the slip direction an unknown (the thesis' 5.11/5.13 with ŝ free): its friction opposes its
    slip with the full cone value, f⊥ + μ f_n ŝ = 0, and its step (body-relative, projected on
    the tangent plane P = I − n̂n̂ᵀ at its new position) runs along ŝ, PΔq/size − γŝ = 0 (two
    rows each, in the tangents B of its slip basis, which are independent on the tangent plane),
    with ŝ·n̂ = 0 and |ŝ| = 1: so |f⊥| = μ f_n and f⊥ = −μ f_n PΔq/|PΔq| (backward Euler of the
    slip rule, a return mapping; γ ≥ 0 is the slip over the size). Unlike |f⊥| = μ f_n alone
    these equations stay solvable through f = 0, where a slider's contact breaks (event B).
    """
    S, F, L = interval.slide, interval.force_scale, interval.size
    layout = interval.layout
    p = len(S)
    positions, normals, T, dN = interval.geometry(rho, coordinates)
    forces = interval.forces(positions, rho)
    values = (positions, normals, T, dN, forces)
    f, n, T, dN = forces[S], normals[S], T[S], dN[S]
    f_rate = interval.base_force_rates[S]
    # ∂f_t/∂ξ_(s,c) = C_ts ∂q_s/∂ξ_c: (p, 3, 2p), by one batched product over s
    dF = np.matmul(interval.slide_stiffness, np.transpose(T, (0, 2, 1))).reshape(p, p, 3, 2).transpose(1, 2, 0, 3).reshape(p, 3, 2 * p)
    fr, fl = interval.frictional_rows, interval.frictionless_rows
    q, g = len(fr), len(fl)
    R = np.zeros(2 * p + 4 * q)
    rate = np.zeros(2 * p + 4 * q)
    coupled = np.empty((2 * q + 2 * g, 2 * p))
    local = np.zeros((q, 4, 6))
    own = np.zeros((q, 2, 4))
    xi = np.arange(2 * p).reshape(p, 2)  # columns of ξ
    # frictionless: f·∂q/∂ξ; its own term f·∂²q/∂ξ² = −(f·n̂)(∂q/∂ξ·∂n̂/∂ξ) once f is normal (zero on a plane)
    if g:
        rows = xi[fl].ravel()
        R[rows] = np.einsum("tai,ti->ta", T[fl], f[fl]).ravel() / F
        block = np.matmul(T[fl], dF[fl]).reshape(g, 2, p, 2)
        block[np.arange(g), :, fl, :] -= np.einsum("ti,ti->t", f[fl], n[fl])[:, None, None] * np.einsum("tai,tci->tac", T[fl], dN[fl])
        coupled[2 * q :] = block.reshape(2 * g, 2 * p) / F
        rate[rows] = np.einsum("tai,ti->ta", T[fl], f_rate[fl]).ravel() / F
    if q:
        k = np.arange(q)
        t_rows = S[fr]
        f, n, T, dN, dF_t, f_rate = f[fr], n[fr], T[fr], dN[fr], dF[fr], f_rate[fr]
        B = interval.state.slip_basis[t_rows]
        gamma, s = slips[t_rows], directions[t_rows]
        mu = interval.mu[t_rows]
        T_c = np.transpose(T, (0, 2, 1))  # (q, 3, 2) ∂q/∂ξ_c
        dN_c = np.transpose(dN, (0, 2, 1))
        f_n = np.einsum("ti,ti->t", f, n)
        tangential = f - f_n[:, None] * n
        step = positions[t_rows] - interval.centers(rho)[interval.state.body[t_rows]] - base[t_rows]
        along = np.einsum("ti,ti->t", step, n)
        Bs, Bn = np.einsum("tai,ti->ta", B, s), np.einsum("tai,ti->ta", B, n)
        R[xi[fr]] = np.einsum("tai,ti->ta", B, (step - along[:, None] * n) / L) - gamma[:, None] * Bs
        R[layout.global_rows[: 2 * q].reshape(q, 2)] = (np.einsum("tai,ti->ta", B, tangential) + (mu * f_n)[:, None] * Bs) / F
        R[2 * p + 2 * q + k] = np.einsum("ti,ti->t", s, n)
        R[2 * p + 3 * q + k] = 0.5 * (np.einsum("ti,ti->t", s, s) - 1.0)
        # its own rows: PΔq/size − γŝ (∂(PΔq)/∂ξ = P ∂q − (Δq·n̂) ∂n̂ − (Δq·∂n̂) n̂ on its own coordinates, ∂q ⟂ n̂), ŝ·n̂, |ŝ|
        f_dN = np.einsum("ti,tci->tc", f, dN)
        d_step = T_c - along[:, None, None] * dN_c - n[:, :, None] * np.einsum("ti,tci->tc", step, dN)[:, None, :]
        local[:, :2, :2] = np.matmul(B, d_step) / L
        local[:, :2, 2] = -Bs
        local[:, :2, 3:] = -gamma[:, None, None] * B
        local[:, 2, :2] = np.einsum("ti,tci->tc", s, dN)
        local[:, 2, 3:] = n
        local[:, 3, 3:] = s
        # friction rows f⊥ + μ f_n ŝ: ∂f⊥ = P ∂f − ((f·∂n̂) n̂ + f_n ∂n̂) (own coordinates), ∂f_n = n̂·∂f + f·∂n̂ (own)
        normal_part = np.matmul(n[:, None, :], dF_t)  # n̂·∂f: (q, 1, 2p)
        block = np.matmul(B, dF_t) + (mu[:, None] * Bs - Bn)[:, :, None] * normal_part
        block.reshape(q, 2, p, 2)[k, :, fr, :] += (mu[:, None] * Bs - Bn)[:, :, None] * f_dN[:, None, :] - f_n[:, None, None] * np.matmul(
            B, dN_c
        )
        coupled[: 2 * q] = block.reshape(2 * q, 2 * p) / F
        own[:, :, 1:] = (mu * f_n)[:, None, None] * B / F
        rate_normal = np.einsum("ti,ti->t", f_rate, n)
        rate[layout.global_rows[: 2 * q].reshape(q, 2)] = (
            np.einsum("tai,ti->ta", B, f_rate) - rate_normal[:, None] * Bn + (mu * rate_normal)[:, None] * Bs
        ) / F
    return values, R, SlipJacobian(layout, local, coupled, own), rate
