"""Exhaustive screening of two-finger placements (issue 17): every candidate pair at once, exactly.

The flexibility A = [K⁺]_cc of the thesis (3.8) does not depend on which nodes are in contact, so the K⁺
columns of the candidate nodes' DOFs (one solve with several right-hand sides, `boundary_block`) hold every
pair's blocks: for F1 at node i, F2 at node j and the adversary A at node k, the (4, 4) block A_ij and the
(6, 6) block A_ijk are rows and columns of one matrix. Each pair's fixed point-contact quantities are then
small dense algebra on them, done for all pairs together on stacked arrays (`screen_pairs`):

- the unit stable and pure squeezes' strain energies per ρ², (3.16) and (3.17);
- whether the squeeze is admissible under friction: its contact forces lie along the line through p_i and
  p_j (C = ûûᵀ/(ûᵀAû), Theorem 3.3.2, for the pure squeeze as for the stable one), and each must be inside
  its finger's friction cone about the inward normal; the margin is atan μ minus the force's angle to it;
- the minimum-work resistance of §4.1 (stable: δ̄ ∈ col(C); pure: δ̄ ∈ col(AC)) to A's translation a:
  W*, d1, d2 and each finger's share, by the null-space method of `solver.resistance.optimal_resistance`;
  the optimal translations are linear in a, so W* is a quadratic form aᵀQa (`work_form`) that gives the
  work against any other direction of the adversary at no cost (`fan_works`);
- the friction margins of F1 and F2 at the end of that resistance, the squeeze's forces included (point
  contacts: the forces add, the squeeze's field being force-free at A's node).

Every quantity equals the per-pair computation of `solver.squeeze` and `solver.resistance` to round-off
(tests/test_planning.py checks 1e-10). Pairs are local indices into a `BoundaryBlock`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from solver.arrays import BoolArray, FloatArray, IntArray
from solver.closure import pickup_force_closure
from solver.pickup import RestingSolid, surface_vertex_normals
from solver.reduced import ContactReduction

SqueezeKind = Literal["stable", "pure"]
ResistanceKind = Literal["stable", "pure"]
PAIR_CHUNK = 16384
"""Pairs whose stacked (6, 6) blocks are formed at once: 16k pairs are a few MB per array."""
RANK_TOLERANCE = 1e-10
"""Relative singular value under which a resistance constraint counts as rank-deficient (as in solver.resistance)."""


@dataclass(frozen=True, eq=False)
class BoundaryBlock:
    """K⁺ at the DOFs of the nodes fingers may touch.

    nodes: (b,) node ids; positions: (b, 2) m; normals: (b, 2) outward unit normals at rest;
    flexibility: (2b, 2b) K⁺ at their DOFs (node-major), m/N, symmetric; rigid: (2b, 3) the rows of
    the orthonormal rigid modes there.
    """

    nodes: IntArray
    positions: FloatArray
    normals: FloatArray
    flexibility: FloatArray
    rigid: FloatArray


@dataclass(frozen=True)
class AdversaryPush:
    """The adversary at local node `index` of the block, translating by `translation` (2,) m, resisted `kind`."""

    index: int
    translation: tuple[float, float]
    kind: ResistanceKind = "stable"


@dataclass(frozen=True)
class Preload:
    """The pre-grasp squeeze of depth ρ = `depth` (m, ‖δ̄‖) along the unit `kind` squeeze; depth 0: the fingers just touch."""

    kind: SqueezeKind = "stable"
    depth: float = 0.0


@dataclass(frozen=True, eq=False)
class PairScreen:
    """The fixed point-contact quantities of P pairs (F1 at pairs[:, 0], F2 at pairs[:, 1]).

    stable_energy, pure_energy: (P,) U/ρ² of the unit stable (3.16) and pure (3.17) squeezes, J/m²
    squeeze_margin: (P, 2) rad, atan μ − the angle of the squeeze force on each finger's node to its inward normal
    admissible: (P,) both squeeze margins ≥ 0
    resistible: (P,) a resisting translation exists (always for stable resistance)
    translations: (P, 2, 2) d1, d2 of the minimum-work resistance to the adversary, m (NaN where not resistible)
    work, work_per_finger: (P,), (P, 2) W* and the shares of F1, F2, J (NaN where not resistible)
    work_form: (P, 2, 2) symmetric Q with W*(a') = a'ᵀ Q a' for any translation a' of the adversary, J/m²
        (NaN for pure resistance whose constraint is rank-deficient: resistible only along some directions)
    resistance_margin: (P, 2) rad, the friction margins of F1, F2 at the end of the resistance, the preload's
        forces included (NaN where not resistible)
    """

    pairs: IntArray
    stable_energy: FloatArray
    pure_energy: FloatArray
    squeeze_margin: FloatArray
    admissible: BoolArray
    resistible: BoolArray
    translations: FloatArray
    work: FloatArray
    work_per_finger: FloatArray
    work_form: FloatArray
    resistance_margin: FloatArray


def loop_normals(positions: FloatArray) -> FloatArray:
    """(b, 2) outward unit normals of a counter-clockwise boundary loop at rest: at each node, the normal of
    the chord of its two neighbours (`solver.grasp.outward_normal`, for every node at once)."""
    chords = np.roll(positions, -1, axis=0) - np.roll(positions, 1, axis=0)
    normals = np.column_stack([chords[:, 1], -chords[:, 0]])
    unit: FloatArray = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    return unit


def boundary_block(red: ContactReduction, loop: IntArray, candidates: IntArray) -> BoundaryBlock:
    """The block of the `candidates` (node ids on the counter-clockwise `loop`): their K⁺ columns in one solve."""
    if red.dimension != 2:
        raise ValueError("boundary_block: 2D reductions only")
    loop = np.asarray(loop, dtype=np.int64)
    candidates = np.asarray(candidates, dtype=np.int64)
    where = {int(node): k for k, node in enumerate(loop.tolist())}
    missing = [int(node) for node in candidates.tolist() if int(node) not in where]
    if missing:
        raise ValueError(f"boundary_block: node {missing[0]} is not on the boundary loop")
    normals = loop_normals(red.nodes[loop])[[where[int(node)] for node in candidates.tolist()]]
    dofs = (2 * candidates[:, None] + np.arange(2)).ravel()
    red.cache_columns(dofs)
    flexibility = red.flexibility_block(dofs, dofs)
    return BoundaryBlock(
        nodes=candidates,
        positions=red.nodes[candidates].copy(),
        normals=normals,
        flexibility=0.5 * (flexibility + flexibility.T),
        rigid=red.rigid_modes[dofs].copy(),
    )


def unordered_pairs(count: int, exclude: tuple[int, ...] = ()) -> IntArray:
    """(P, 2) local pairs i < j of `count` nodes, none of them in `exclude`, in lexicographic order."""
    keep = np.setdiff1d(np.arange(count), np.asarray(exclude, dtype=np.int64))
    first, second = np.triu_indices(len(keep), k=1)
    pairs: IntArray = np.column_stack([keep[first], keep[second]]).astype(np.int64)
    return pairs


def ordered_pairs(count: int, exclude: tuple[int, ...] = ()) -> IntArray:
    """(P, 2) local pairs i ≠ j of `count` nodes, none of them in `exclude` (for fingers that differ)."""
    keep = np.setdiff1d(np.arange(count), np.asarray(exclude, dtype=np.int64))
    first, second = np.meshgrid(keep, keep, indexing="ij")
    distinct = first != second
    pairs: IntArray = np.column_stack([first[distinct], second[distinct]]).astype(np.int64)
    return pairs


def tips_clear(block: BoundaryBlock, pairs: IntArray, radii: tuple[float, float], adversary: int, adversary_radius: float) -> BoolArray:
    """(P,) whether the round tips touching each pair's nodes along their normals (at rest) keep clear of each
    other and of the adversary's tip: centre distances at least the sums of the radii."""
    first = block.positions[pairs[:, 0]] + radii[0] * block.normals[pairs[:, 0]]
    second = block.positions[pairs[:, 1]] + radii[1] * block.normals[pairs[:, 1]]
    adversary_centre = block.positions[adversary] + adversary_radius * block.normals[adversary]
    clear: BoolArray = (
        (np.linalg.norm(first - second, axis=1) >= radii[0] + radii[1])
        & (np.linalg.norm(first - adversary_centre, axis=1) >= radii[0] + adversary_radius)
        & (np.linalg.norm(second - adversary_centre, axis=1) >= radii[1] + adversary_radius)
    )
    return clear


def screen_pairs(
    block: BoundaryBlock, pairs: IntArray, mu: tuple[float, float], adversary: AdversaryPush, preload: Preload = Preload()
) -> PairScreen:
    """The fixed point-contact quantities (see `PairScreen`) of every pair, with F1's friction coefficient mu[0] and F2's mu[1]."""
    pairs = np.asarray(pairs, dtype=np.int64)
    b = len(block.nodes)
    if pairs.ndim != 2 or pairs.shape[1] != 2:
        raise ValueError(f"pairs must have shape (P, 2), got {pairs.shape}")
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= b):
        raise ValueError(f"pairs: local node indices must be in [0, {b - 1}]")
    if np.any(pairs[:, 0] == pairs[:, 1]) or np.any(pairs == adversary.index):
        raise ValueError("pairs: the two fingers and the adversary need three distinct nodes")
    if adversary.kind not in ("stable", "pure") or preload.kind not in ("stable", "pure"):
        raise ValueError("adversary.kind and preload.kind must be 'stable' or 'pure'")
    if not preload.depth >= 0:
        raise ValueError(f"preload.depth must be >= 0, got {preload.depth}")
    parts = [_screen_chunk(block, pairs[start : start + PAIR_CHUNK], mu, adversary, preload) for start in range(0, len(pairs), PAIR_CHUNK)]
    if not parts:
        parts = [_screen_chunk(block, pairs, mu, adversary, preload)]
    return PairScreen(**{name: np.concatenate([getattr(part, name) for part in parts]) for name in PairScreen.__dataclass_fields__})


def fan_directions(translation: tuple[float, float], half_angle_deg: float, count: int) -> FloatArray:
    """(count, 2) translations of the adversary's length, turned from `translation` by evenly spaced angles
    in [−half_angle, +half_angle] (the translation itself when count is 1)."""
    if count < 1 or not 0 <= half_angle_deg <= 180:
        raise ValueError("a fan needs count >= 1 and a half angle in [0, 180] degrees")
    base = np.arctan2(translation[1], translation[0])
    angles = base + np.radians(np.linspace(-half_angle_deg, half_angle_deg, count) if count > 1 else np.zeros(1))
    directions: FloatArray = np.hypot(*translation) * np.column_stack([np.cos(angles), np.sin(angles)])
    return directions


def fan_works(screen: PairScreen, translations: FloatArray) -> FloatArray:
    """(P, F) W* of each pair against each of the F adversary translations (F, 2), from `work_form`."""
    works: FloatArray = np.einsum("fi,pij,fj->pf", translations, screen.work_form, translations)
    return works


def friction_margin(forces: FloatArray, normals: FloatArray, mu: FloatArray) -> FloatArray:
    """atan μ − the angle (rad) between each force (…, 2) a finger exerts and the inward normal −n: ≥ 0 inside the cone."""
    inward = -normals
    along = np.einsum("...i,...i->...", forces, inward)
    across = np.abs(forces[..., 0] * inward[..., 1] - forces[..., 1] * inward[..., 0])
    margin: FloatArray = np.arctan(mu) - np.arctan2(across, along)
    return margin


def _screen_chunk(block: BoundaryBlock, pairs: IntArray, mu: tuple[float, float], adversary: AdversaryPush, preload: Preload) -> PairScreen:
    P = len(pairs)
    i, j, k = pairs[:, 0], pairs[:, 1], np.full(len(pairs), adversary.index)
    dofs = np.column_stack([2 * i, 2 * i + 1, 2 * j, 2 * j + 1, 2 * k, 2 * k + 1])  # (P, 6), node-major
    A = block.flexibility[dofs[:, :, None], dofs[:, None, :]]  # (P, 6, 6)
    B = block.rigid[dofs]  # (P, 6, 3)
    p_i, p_j = block.positions[i], block.positions[j]
    separation = np.linalg.norm(p_i - p_j, axis=1)
    u = np.concatenate([p_j - p_i, p_i - p_j], axis=1) / (np.sqrt(2.0) * separation[:, None])  # (3.14)
    A2 = A[:, :4, :4]
    Au = np.einsum("pij,pj->pi", A2, u)
    uAu = np.einsum("pi,pi->p", u, Au)
    AuAu = np.einsum("pi,pi->p", Au, Au)
    stable_energy = 1.0 / (2.0 * uAu)
    pure_energy = uAu / (2.0 * AuAu)
    normals = block.normals[np.column_stack([i, j])]  # (P, 2, 2)
    mus = np.asarray(mu, dtype=float)
    squeeze_margin = friction_margin(u.reshape(P, 2, 2), normals, mus)
    # The preload's forces: C2 û = û/(ûᵀAû) for the stable squeeze, C2 v̂ = û/‖Aû‖ for the pure one.
    scale = 1.0 / uAu if preload.kind == "stable" else 1.0 / np.sqrt(AuAu)
    preload_forces = preload.depth * scale[:, None] * u

    C, E = _reduced_blocks(A, B)
    basis = B if adversary.kind == "stable" else E
    G = np.transpose(basis[:, :4, :], (0, 2, 1))  # (P, 3, 4): constraint on (d1, d2)
    h = -np.transpose(basis[:, 4:, :], (0, 2, 1))  # (P, 3, 2): per unit adversary translation along x, y
    H = C[:, :4, :4]
    g = 0.5 * C[:, :4, 4:]  # (P, 4, 2)
    left, singular, right = np.linalg.svd(G)
    full_rank = singular[:, -1] > RANK_TOLERANCE * singular[:, 0]
    X = np.full((P, 4, 2), np.nan)  # optimal (d1, d2) per unit adversary translation: x = X a
    if np.any(full_rank):
        rows = np.flatnonzero(full_rank)
        particular = np.einsum("pki,pk,pkc->pic", right[rows, :3, :], 1.0 / singular[rows], np.einsum("pjk,pjc->pkc", left[rows], h[rows]))
        null = right[rows, 3, :]  # (R, 4): the one direction left free
        Hn = np.einsum("pij,pj->pi", H[rows], null)
        curvature = np.einsum("pi,pi->p", null, Hn)
        slope = np.einsum("pi,pic->pc", null, np.einsum("pij,pjc->pic", H[rows], particular) + g[rows])
        X[rows] = particular - null[:, :, None] * (slope / curvature[:, None])[:, None, :]
    a = np.asarray(adversary.translation, dtype=float)
    x = np.einsum("pic,c->pi", X, a)
    resistible = full_rank.copy()
    for row in np.flatnonzero(~full_rank):
        solution = _resist_one(C[row], basis[row], a)
        if solution is not None:
            x[row], resistible[row] = solution, True
    delta = np.concatenate([x, np.broadcast_to(a, (P, 2))], axis=1)
    forces = np.einsum("pij,pj->pi", C, delta)
    work_per_finger = 0.5 * np.column_stack(
        [np.einsum("pi,pi->p", x[:, :2], forces[:, :2]), np.einsum("pi,pi->p", x[:, 2:], forces[:, 2:4])]
    )
    form = 0.5 * (np.einsum("pic,pij,pjd->pcd", X, H, X) + np.einsum("pic,pid->pcd", X, C[:, :4, 4:]))
    resistance_margin = friction_margin((preload_forces + forces[:, :4]).reshape(P, 2, 2), normals, mus)
    resistance_margin[~resistible] = np.nan
    return PairScreen(
        pairs=pairs,
        stable_energy=stable_energy,
        pure_energy=pure_energy,
        squeeze_margin=squeeze_margin,
        admissible=np.all(squeeze_margin >= 0.0, axis=1),
        resistible=resistible,
        translations=x.reshape(P, 2, 2),
        work=work_per_finger.sum(axis=1),
        work_per_finger=work_per_finger,
        work_form=0.5 * (form + np.transpose(form, (0, 2, 1))),
        resistance_margin=resistance_margin,
    )


def _reduced_blocks(A: FloatArray, B: FloatArray) -> tuple[FloatArray, FloatArray]:
    """C and E of (3.9) for stacked A (P, m, m) and B (P, m, r): C = A⁻¹ − A⁻¹B S⁻¹BᵀA⁻¹, E = A⁻¹B S⁻¹, S = BᵀA⁻¹B."""
    A_inverse = np.linalg.inv(A)
    A_inverse_B = A_inverse @ B
    S = np.transpose(B, (0, 2, 1)) @ A_inverse_B
    E = np.transpose(np.linalg.solve(S, np.transpose(A_inverse_B, (0, 2, 1))), (0, 2, 1))
    C = A_inverse - A_inverse_B @ np.transpose(E, (0, 2, 1))
    return 0.5 * (C + np.transpose(C, (0, 2, 1))), E


def _resist_one(C: FloatArray, basis: FloatArray, a: FloatArray) -> FloatArray | None:
    """(d1, d2) of one rank-deficient pair as `solver.resistance.optimal_resistance` finds them; None if none resists a."""
    G, h = basis[:4].T, -basis[4:].T @ a
    particular = np.asarray(np.linalg.lstsq(G, h, rcond=None)[0], dtype=np.float64)
    scale = np.linalg.norm(G) * np.linalg.norm(particular) + np.linalg.norm(h)
    if np.linalg.norm(G @ particular - h) > 1e-9 * max(scale, np.finfo(float).tiny):
        return None
    H, g = C[:4, :4], 0.5 * C[:4, 4:] @ a
    _, singular, vt = np.linalg.svd(G)
    rank = int(np.sum(singular > RANK_TOLERANCE * singular[0])) if singular.size and singular[0] > 0 else 0
    null = vt[rank:].T
    if not null.shape[1]:
        return particular
    z = np.linalg.lstsq(null.T @ H @ null, -(null.T @ (H @ particular + g)), rcond=None)[0]
    solution: FloatArray = particular + null @ z
    return solution


@dataclass(frozen=True, eq=False)
class SurfaceBlock:
    """K⁺ at the DOFs of the surface vertices fingertips may touch (a 3D solid).

    nodes: (b,) node ids; positions: (b, 3) m; normals: (b, 3) outward unit normals at rest (area-weighted);
    flexibility: (3b, 3b) K⁺ at their DOFs (node-major), m/N, symmetric.
    """

    nodes: IntArray
    positions: FloatArray
    normals: FloatArray
    flexibility: FloatArray


@dataclass(frozen=True, eq=False)
class SurfacePairScreen:
    """The fixed point-contact squeeze of P pairs of surface vertices (F1 at pairs[:, 0], F2 at pairs[:, 1]).

    With two point contacts the only self-equilibrated forces are equal and opposite along the line through
    them, so C = ûûᵀ/(ûᵀAû) as in 2D (Theorem 3.3.2; û (6,) of 3.14 in three dimensions):

    stable_energy, pure_energy: (P,) U/ρ² of the unit stable (3.16) and pure (3.17) squeezes, J/m²
    squeeze_force: (P,) the stable squeeze's force on each finger per unit ρ, N/m (1/(√2 ûᵀAû))
    squeeze_margin: (P, 2) rad, atan μ − the angle between that force and each finger's inward normal
    admissible: (P,) both margins ≥ 0: the squeeze holds both contacts inside their friction cones
    """

    pairs: IntArray
    stable_energy: FloatArray
    pure_energy: FloatArray
    squeeze_force: FloatArray
    squeeze_margin: FloatArray
    admissible: BoolArray


def surface_block(red: ContactReduction, candidates: IntArray, normals: FloatArray) -> SurfaceBlock:
    """The block of the `candidates` (surface node ids, with their (b, 3) outward unit `normals`): their K⁺ columns in one solve."""
    if red.dimension != 3:
        raise ValueError("surface_block: 3D reductions only")
    candidates = np.asarray(candidates, dtype=np.int64)
    normals = np.asarray(normals, dtype=float)
    if normals.shape != (len(candidates), 3) or not np.allclose(np.linalg.norm(normals, axis=1), 1.0):
        raise ValueError(f"surface_block: normals must be ({len(candidates)}, 3) unit vectors")
    dofs = (3 * candidates[:, None] + np.arange(3)).ravel()
    red.cache_columns(dofs)
    flexibility = red.flexibility_block(dofs, dofs)
    return SurfaceBlock(candidates, red.nodes[candidates].copy(), normals.copy(), 0.5 * (flexibility + flexibility.T))


def cone_margin(forces: FloatArray, normals: FloatArray, mu: FloatArray) -> FloatArray:
    """atan μ − the angle (rad) between each force (…, 3) a finger exerts and the inward normal −n: ≥ 0 inside the circular cone."""
    inward = -normals
    along = np.einsum("...i,...i->...", forces, inward)
    across = np.linalg.norm(forces - along[..., None] * inward, axis=-1)
    margin: FloatArray = np.arctan(mu) - np.arctan2(across, along)
    return margin


def screen_surface_pairs(block: SurfaceBlock, pairs: IntArray, mu: float) -> SurfacePairScreen:
    """Every pair's squeeze quantities (`SurfacePairScreen`), in chunks of `PAIR_CHUNK`; `pairs` (P, 2) are
    local indices into `block`, μ the fingertips' friction."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if np.any(pairs[:, 0] == pairs[:, 1]):
        raise ValueError("screen_surface_pairs: a pair must be two distinct vertices")
    parts = [_screen_surface_chunk(block, pairs[start : start + PAIR_CHUNK], mu) for start in range(0, len(pairs), PAIR_CHUNK)]
    if not parts:
        empty = np.zeros(0)
        return SurfacePairScreen(pairs, empty, empty, empty, np.zeros((0, 2)), np.zeros(0, dtype=bool))
    return SurfacePairScreen(
        pairs=pairs,
        stable_energy=np.concatenate([p.stable_energy for p in parts]),
        pure_energy=np.concatenate([p.pure_energy for p in parts]),
        squeeze_force=np.concatenate([p.squeeze_force for p in parts]),
        squeeze_margin=np.concatenate([p.squeeze_margin for p in parts]),
        admissible=np.concatenate([p.admissible for p in parts]),
    )


def _screen_surface_chunk(block: SurfaceBlock, pairs: IntArray, mu: float) -> SurfacePairScreen:
    P = len(pairs)
    i, j = pairs[:, 0], pairs[:, 1]
    dofs = np.column_stack([3 * i, 3 * i + 1, 3 * i + 2, 3 * j, 3 * j + 1, 3 * j + 2])  # (P, 6), node-major
    A = block.flexibility[dofs[:, :, None], dofs[:, None, :]]  # (P, 6, 6)
    p_i, p_j = block.positions[i], block.positions[j]
    separation = np.linalg.norm(p_i - p_j, axis=1)
    u = np.concatenate([p_j - p_i, p_i - p_j], axis=1) / (np.sqrt(2.0) * separation[:, None])  # (3.14)
    Au = np.einsum("pij,pj->pi", A, u)
    uAu = np.einsum("pi,pi->p", u, Au)
    AuAu = np.einsum("pi,pi->p", Au, Au)
    margin = cone_margin(u.reshape(P, 2, 3), block.normals[np.column_stack([i, j])], np.full(2, mu))
    return SurfacePairScreen(
        pairs=pairs,
        stable_energy=1.0 / (2.0 * uAu),
        pure_energy=uAu / (2.0 * AuAu),
        squeeze_force=1.0 / (np.sqrt(2.0) * uAu),
        squeeze_margin=margin,
        admissible=np.all(margin >= 0.0, axis=1),
    )


@dataclass(frozen=True, eq=False)
class PickupScreen:
    """Every reachable pair of a rested solid's surface vertices screened for the pickup (issue 17, 3D).

    block: the reachable vertices' `SurfaceBlock`; screen: their unordered pairs' squeezes;
    closure_tested: (P,) whether Algorithm 2's step-1 force-closure test was run on the pair (the admissible
    pairs, best margin first, up to the limit); force_closure: (P,) its outcome (False where not tested);
    order: (P,) the pairs best first: force closure, then the smaller squeeze margin (the friction left to
    lift with), then the lower stable energy (a softer squeeze).
    """

    block: SurfaceBlock
    screen: SurfacePairScreen
    closure_tested: BoolArray
    force_closure: BoolArray
    order: IntArray


def reachable_vertices(positions: FloatArray, normals: FloatArray, table_height: float, tip_radius: float) -> BoolArray:
    """(b,) whether a fingertip of `tip_radius` touching each surface vertex from outside (centre p + r n̂)
    stays clear of the table plane z = `table_height` (centre at least r above it)."""
    clear: BoolArray = positions[:, 2] + tip_radius * normals[:, 2] >= table_height + tip_radius
    return clear


def screen_pickup(
    solid: RestingSolid, tip_radius: float, mu_finger: float, mu_table: float, closure_limit: int = 200, allowed: BoolArray | None = None
) -> PickupScreen:
    """Screen every pair of the rested `solid`'s reachable surface vertices (`reachable_vertices`; `allowed`
    (s,) restricts the surface nodes further, in `mesh.surface_nodes` order), the table's contacts excluded:
    the squeeze of each (`screen_surface_pairs`), then Algorithm 2's force-closure test (fingers and the
    table triangle, `pickup_force_closure`) on the admissible pairs, best squeeze margin first, up to
    `closure_limit` of them (one small LP each)."""
    if not (np.isfinite(tip_radius) and tip_radius > 0):
        raise ValueError(f"screen_pickup: tip_radius (m) must be positive and finite, got {tip_radius}")
    if closure_limit < 0:
        raise ValueError(f"screen_pickup: closure_limit must be >= 0, got {closure_limit}")
    mesh = solid.mesh
    surface = mesh.surface_nodes
    normals = surface_vertex_normals(mesh.nodes, mesh.surface)[surface]
    reachable = reachable_vertices(mesh.nodes[surface], normals, solid.table_height, tip_radius)
    reachable &= ~np.isin(surface, solid.table_triangle)
    if allowed is not None:
        reachable &= np.asarray(allowed, dtype=bool)
    if np.count_nonzero(reachable) < 2:
        raise ValueError(f"screen_pickup: fewer than two surface vertices are reachable by a tip of radius {tip_radius} m above the table")
    block = surface_block(solid.reduction, surface[reachable], normals[reachable])
    screen = screen_surface_pairs(block, unordered_pairs(len(block.nodes)), mu_finger)
    worst_margin = screen.squeeze_margin.min(axis=1)
    tested = np.zeros(len(screen.pairs), dtype=bool)
    closure = np.zeros(len(screen.pairs), dtype=bool)
    admissible = np.flatnonzero(screen.admissible)
    q, r, t = (int(node) for node in solid.table_triangle)
    for row in admissible[np.argsort(-worst_margin[admissible], kind="stable")][:closure_limit]:
        fingers = (int(block.nodes[screen.pairs[row, 0]]), int(block.nodes[screen.pairs[row, 1]]))
        closure[row] = pickup_force_closure(mesh, fingers, (q, r, t), mu_finger, mu_table).force_closure
        tested[row] = True
    order = np.lexsort((screen.stable_energy, -worst_margin, ~closure)).astype(np.int64)
    return PickupScreen(block, screen, tested, closure, order)
