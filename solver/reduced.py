"""Contact-reduced stiffness: forces and deformation from specified contact displacements.

Thesis eqs. (3.8)–(3.10) (3D: 5.6–5.10). For m contact nodes with specified displacements δ̄
(the other nodes force-free) the contact forces are f̄ = C δ̄ and the rigid-body part of the
displacement field is β = Eᵀ δ̄, where C and E are blocks of M⁻¹, M = [[A, B], [Bᵀ, 0]],
A = [K⁺]_cc the contact block of the pseudo-inverse of K and B the contact rows of the
rigid modes (3.7). The whole field is δ = K⁺[:, c] f̄ + Q β.

With an external body load L (3D gravity G of §5.2, eqs. 5.4–5.10) the field is
Δ = K⁺(F + L) + Q b with Qᵀ(F + L) = 0 (the rigid part of the load is balanced by the contacts),
so Δ̄ = A F̄ + B b + D̄ with D = K⁺L (the deflection under the non-rigid part of the load) and
Bᵀ F̄ = −QᵀL, i.e. M (F̄, b) = (Δ̄ − D̄, −QᵀL) (5.7) and
F̄ = C(Δ̄ − D̄) − E QᵀL, b = Eᵀ(Δ̄ − D̄) − H QᵀL, Δ = K⁺[:, c] F̄ + D + Q b (5.10, 5.6).
For gravity with the origin at the centre of mass −QᵀG is the thesis' (0, 0, mg/√n, 0, 0, 0)
up to the rotation rows, which are zero only when the nodes' centroid is also on the vertical
through the centre of mass (our rotation modes are orthogonalised against the translations, so
they turn about the nodes' centroid); the general −QᵀL expresses force and moment balance for
any origin and mesh. The thesis prints (5.10) as C(Δ̄ − D̄) − (mg/√n) e₃; block-multiplying
(5.7) by (5.9) gives + (mg/√n) e₃, the only sign with Σ f_z = +mg, which is what is implemented.

Two strategies (`method=`):
- "spectral": the thesis literally — dense eigendecomposition K = VΛVᵀ (3.6), A = Σ v̄v̄ᵀ/λ,
  then M inverted. O(N³) time and O(N²) memory: the reference, for small meshes.
- "sparse" (default): K⁺ = P G P with G the inverse of K grounded on r well-chosen DOFs (factored
  once by sparse Cholesky) and P = I − QQᵀ; a load's D = P G P L costs one solve, cached. K⁺ does not depend on the contact set, so its
  columns at contact DOFs are computed once each (one solve per DOF) and cached; a contact set
  that gains one node costs d new solves. C and E then follow from a Cholesky factor of the
  small dense A (Schur complement), never forming an N×N dense matrix.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import scipy.linalg as sla
import scipy.sparse as sp
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]
from scipy.linalg.blas import dgemm

from solver.factorization import Backend, factorize
from solver.fem import rigid_modes

Method = Literal["sparse", "spectral"]

LOAD_CACHE_SIZE = 4
"""Deflections D = K⁺L kept per ContactReduction (one per distinct load; gravity needs one)."""
BLOCK_CACHE_SIZE = 16
"""Contact sets whose blocks are kept (least recently used dropped first)."""
MAX_DERIVED_CHANGES = 64
"""Node additions and removals accumulated by updating cached blocks before they are recomputed afresh."""
PREFETCH_NODES = 15
"""With `ContactReduction.prefetch_near`, the K⁺ columns a request needs are solved together with those of
up to this many uncached candidate nodes nearest to the requested ones: a solve with several right-hand
sides costs much less per column (on an 8.5k-node disk, 2 columns 4 ms, 32 columns 30 ms), and contacts
grow into their neighbours. 15 nodes make 32 right-hand sides in 2D with the requested node's 2."""
COLUMN_CHUNK = 64
"""Cached K⁺ columns are stored in blocks of this many, so that caching more never copies the old ones
(and a product with the columns of one contact set reads little of the blocks it does not use)."""


@dataclass(frozen=True, eq=False)
class ContactBlocks:
    """The blocks of M (3.8) and M⁻¹ (3.9) for one ordered contact set.

    contact_nodes: (m,) int, in the order of the rows; contact DOFs are node-major, d per node.
    A: (d·m, d·m) flexibility [K⁺]_cc, metres per newton
    B: (d·m, r) contact rows of the orthonormal rigid modes
    C: (d·m, d·m) reduced stiffness, newtons per metre: f̄ = C δ̄
    E: (d·m, r) rigid-mode coefficients of the field: β = Eᵀ δ̄
    H: (r, r) the remaining block of M⁻¹ (5.9), −(BᵀA⁻¹B)⁻¹ = −EᵀAE, metres per newton
    """

    contact_nodes: npt.NDArray[np.int64]
    A: npt.NDArray[np.float64]
    B: npt.NDArray[np.float64]
    C: npt.NDArray[np.float64]
    E: npt.NDArray[np.float64]
    H: npt.NDArray[np.float64]


class ContactReduction:
    """Factor-once map from contact-node displacements to contact forces and the displacement field.

    K: (n·d, n·d) sparse or dense stiffness (DOFs node-major); nodes: (n, d) float, metres.
    The object holds the factorisation and a cache of flexibility columns; results are returned,
    never stored.
    """

    def __init__(
        self,
        K: sp.spmatrix | npt.NDArray[np.float64],
        nodes: npt.NDArray[np.float64],
        method: Method = "sparse",
        factorization: Backend = "auto",
    ) -> None:
        nodes = np.asarray(nodes, dtype=float)
        if nodes.ndim != 2 or nodes.shape[1] not in (2, 3):
            raise ValueError(f"nodes must have shape (n, 2) or (n, 3), got {nodes.shape}")
        if method not in ("sparse", "spectral"):
            raise ValueError(f"method must be 'sparse' or 'spectral', got {method!r}")
        n, d = nodes.shape
        # scipy-stubs' csr_matrix() takes its private _spbase only, not sp.spmatrix, though every spmatrix is one.
        K = sp.csr_matrix(K, dtype=float)  # type: ignore[arg-type]
        if K.shape != (n * d, n * d):
            raise ValueError(f"K must have shape ({n * d}, {n * d}) for {n} nodes in {d}D, got {K.shape}")
        if not np.all(np.isfinite(K.data)):
            raise ValueError("K: entries must be finite")
        scale = abs(K).max()
        if abs(K - K.T).max() > 1e-10 * scale:
            raise ValueError("K must be symmetric")
        self.nodes = nodes
        self.dimension = d
        self.n_nodes = n
        self.method: Method = method
        self.rigid_modes = rigid_modes(nodes)
        self._slots: dict[int, int] = {}
        self._recent_blocks: dict[bytes, ContactBlocks] = {}
        self._block_changes: dict[bytes, int] = {}
        self._chunks: list[npt.NDArray[np.float64]] = []
        self._n_columns = 0
        self._row_order: npt.NDArray[np.int64] | None = None  # block row k holds natural DOF _row_order[k]
        self._row_position: npt.NDArray[np.int64] | None = None
        self._priority = 0
        self._prefetch_candidates: npt.NDArray[np.int64] | None = None
        self._prefetch_count = 0
        self._deflections: dict[str, npt.NDArray[np.float64]] = {}
        if method == "spectral":
            self._init_spectral(K)
        else:
            self._init_sparse(K, factorization)

    # ----------------------------------------------------------------- construction
    def _init_spectral(self, K: sp.csr_matrix) -> None:
        eigenvalues, eigenvectors = np.linalg.eigh(K.toarray())
        r = self.rigid_modes.shape[1]
        # eigh sorts ascending: the r smallest are the rigid modes' zero eigenvalues (3.6).
        self._eigenvalues = eigenvalues[r:]
        self._eigenvectors = eigenvectors[:, r:]
        if self._eigenvalues[0] <= 1e-9 * self._eigenvalues[-1]:
            raise ValueError(f"K has more than {r} zero eigenvalues: the mesh is not connected or K is wrong")

    def _init_sparse(self, K: sp.csr_matrix, factorization: Backend) -> None:
        self._pinned = grounding_dofs(self.nodes, self.rigid_modes)
        free = np.setdiff1d(np.arange(K.shape[0]), self._pinned)
        self._free = free
        self._solve_free = factorize(K[free][:, free], factorization)

    # ----------------------------------------------------------------- flexibility
    def flexibility(self, dofs: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        """Columns K⁺[:, dofs] (n·d, k), metres per newton; new DOFs cost one solve each, then cached."""
        return self._gather(None, self._cached_slots(dofs))

    def flexibility_block(self, rows: npt.NDArray[np.int64], dofs: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        """K⁺[rows, dofs] (r, k) without forming the full columns."""
        return self._gather(np.asarray(rows, dtype=np.int64), self._cached_slots(dofs))

    def apply_flexibility(
        self, dofs: npt.NDArray[np.int64], forces: npt.NDArray[np.float64], rows: npt.NDArray[np.int64] | None = None
    ) -> npt.NDArray[np.float64]:
        """K⁺[rows, dofs] @ forces: the compliant part of the field for forces at `dofs`, at every DOF
        (n·d,) or at `rows` (r,) only (fastest for the rows given to `prioritize_rows`)."""
        slots = np.asarray(self._cached_slots(dofs), dtype=np.int64)
        forces = np.asarray(forces, dtype=float)
        internal = self._internal_rows(rows)
        if internal is None:
            size = self.n_nodes * self.dimension
        else:
            size = self._priority if isinstance(internal, slice) else len(internal)
        result = np.zeros(size)
        chunk_of = slots // COLUMN_CHUNK
        for chunk in np.unique(chunk_of):
            mine = chunk_of == chunk
            # Only the filled prefix of a block: its other columns are uninitialised memory, and
            # garbage times a zero weight is NaN when the garbage is NaN or infinite.
            filled = min(COLUMN_CHUNK, self._n_columns - int(chunk) * COLUMN_CHUNK)
            block = self._chunks[chunk][:, :filled] if internal is None else self._chunks[chunk][internal, :filled]
            if 2 * np.count_nonzero(mine) < filled:
                result += block[:, slots[mine] % COLUMN_CHUNK] @ forces[mine]
            else:
                weights = np.zeros(filled)
                np.add.at(weights, slots[mine] % COLUMN_CHUNK, forces[mine])
                result += block @ weights
        return result if internal is not None or self._row_order is None else result[self._row_position]

    def cache_columns(self, dofs: npt.NDArray[np.int64]) -> None:
        """Compute the K⁺ columns of `dofs` not cached yet in one solve with several right-hand sides
        (a hint for DOFs about to be needed: a blocked solve costs much less per column)."""
        self._cached_slots(dofs)

    def prefetch_near(self, candidates: npt.NDArray[np.int64], count: int = PREFETCH_NODES) -> None:
        """Hint: `candidates` (node ids) may come into contact (a 2D boundary, a 3D surface). From now on
        the K⁺ columns a request needs are solved, in the same solve, with those of the `count` uncached
        candidates nearest (at rest) to the requested nodes. Results do not change; count = 0 switches it off."""
        candidates = np.unique(np.asarray(candidates, dtype=np.int64))
        if len(candidates):
            check_contact_nodes(candidates, self.n_nodes, minimum=1)
        if not count >= 0:
            raise ValueError(f"count must be >= 0, got {count}")
        self._prefetch_candidates, self._prefetch_count = candidates, int(count)

    def _with_prefetch(self, new: list[int]) -> list[int]:
        """The DOFs `new` to solve for, and those of the nearest uncached candidates (`prefetch_near`)."""
        candidates, count, d = self._prefetch_candidates, self._prefetch_count, self.dimension
        if candidates is None or count == 0 or not new:
            return new
        requested = np.unique(np.asarray(new, dtype=np.int64) // d)
        uncached = candidates[[int(d * node) not in self._slots for node in candidates.tolist()]]
        uncached = np.setdiff1d(uncached, requested)
        if not len(uncached):
            return new
        offsets = self.nodes[uncached][:, None, :] - self.nodes[requested][None, :, :]
        distance = np.min(np.einsum("kri,kri->kr", offsets, offsets), axis=1)
        nearest = uncached[np.argsort(distance, kind="stable")[:count]]
        extra = [int(dof) for dof in (d * nearest[:, None] + np.arange(d)).ravel() if int(dof) not in self._slots]
        return new + extra

    def is_cached(self, dofs: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
        """(k,) bool: whether the K⁺ column of each DOF is cached."""
        return np.array([int(dof) in self._slots for dof in np.asarray(dofs).ravel()], dtype=bool)

    def apply_flexibility_batch(self, dofs: list[npt.NDArray[np.int64]], forces: list[npt.NDArray[np.float64]]) -> npt.NDArray[np.float64]:
        """Columns K⁺[:, dofs[k]] @ forces[k] (n·d, K) for K force sets at once: one blocked product per
        column block instead of K matrix–vector products (each reads every cached column)."""
        slots = [np.asarray(self._cached_slots(d), dtype=np.int64) for d in dofs]
        weights = np.zeros((self._n_columns, len(dofs)))
        for k, (s, f) in enumerate(zip(slots, forces)):
            np.add.at(weights[:, k], s, np.asarray(f, dtype=float))
        result = np.zeros((self.n_nodes * self.dimension, len(dofs)))
        for chunk, block in enumerate(self._chunks):
            part = weights[chunk * COLUMN_CHUNK : (chunk + 1) * COLUMN_CHUNK]
            if np.any(part):
                result += block[:, : len(part)] @ part
        return result if self._row_order is None else result[self._row_position]

    def prioritize_rows(self, rows: npt.NDArray[np.int64]) -> None:
        """Store the cached columns with `rows` (distinct DOF indices) first, so that products and
        blocks restricted to them (e.g. the DOFs of nodes that may come into contact) read one
        contiguous part of each column block. Results do not change."""
        rows = np.asarray(rows, dtype=np.int64)
        size = self.n_nodes * self.dimension
        if len(np.unique(rows)) != len(rows) or (len(rows) and (rows.min() < 0 or rows.max() >= size)):
            raise ValueError("rows must be distinct DOF indices")
        order = np.concatenate([rows, np.setdiff1d(np.arange(size), rows)])
        position = np.empty(size, dtype=np.int64)
        position[order] = np.arange(size)
        if self._chunks:
            old_position = self._row_position if self._row_position is not None else np.arange(size)
            self._chunks = [block[old_position[order]] for block in self._chunks]
        self._row_order, self._row_position, self._priority = order, position, len(rows)

    def _internal_rows(self, rows: npt.NDArray[np.int64] | None) -> npt.NDArray[np.int64] | slice | None:
        """Positions in the column blocks of natural DOF `rows`: None (all, block order), a prefix slice, or indices."""
        if rows is None:
            return None
        rows = np.asarray(rows, dtype=np.int64)
        if self._row_position is None:
            return rows
        positions = self._row_position[rows]
        if len(positions) == self._priority and np.array_equal(positions, np.arange(self._priority)):
            return slice(0, self._priority)
        return positions

    def _gather(self, rows: npt.NDArray[np.int64] | None, slot_list: list[int]) -> npt.NDArray[np.float64]:
        """Cached columns at `slot_list` (restricted to `rows` if given), in slot order."""
        slots = np.asarray(slot_list, dtype=np.int64)
        internal = self._internal_rows(rows)
        size = self.n_nodes * self.dimension if rows is None else len(rows)
        out = np.empty((size, len(slots)))
        chunk_of = slots // COLUMN_CHUNK
        for chunk in np.unique(chunk_of):
            mine = np.flatnonzero(chunk_of == chunk)
            columns = slots[mine] % COLUMN_CHUNK
            block = self._chunks[chunk]
            if internal is None:
                out[:, mine] = block[:, columns]
            elif isinstance(internal, slice):
                out[:, mine] = block[internal][:, columns]
            else:
                out[:, mine] = block[np.ix_(internal, columns)]
        if rows is None and self._row_order is not None:
            out = out[self._row_position]
        return out

    def _cached_slots(self, dofs: npt.NDArray[np.int64]) -> list[int]:
        dofs = np.asarray(dofs, dtype=np.int64)
        new = self._with_prefetch([int(dof) for dof in dict.fromkeys(dofs.tolist()) if dof not in self._slots])
        if new:
            # Thin products (n·d × r with r ≤ 6 rigid modes) and a multi-right-hand-side solve: threaded
            # BLAS only synchronises, and on a loaded machine makes them many times slower.
            with threadpool_limits(limits=1, user_api="blas"):
                computed = self._pseudo_inverse_columns(np.asarray(new))
            if self._row_order is not None:
                computed = computed[self._row_order]
            done = 0
            while done < len(new):
                used = self._n_columns % COLUMN_CHUNK
                if used == 0:
                    self._chunks.append(np.empty((self.n_nodes * self.dimension, COLUMN_CHUNK)))
                take = min(COLUMN_CHUNK - used, len(new) - done)
                self._chunks[-1][:, used : used + take] = computed[:, done : done + take]
                done += take
                self._n_columns += take
            start = self._n_columns - len(new)
            self._slots.update({dof: start + k for k, dof in enumerate(new)})
        return [self._slots[int(dof)] for dof in dofs]

    def _pseudo_inverse_columns(self, dofs: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        Q = self.rigid_modes
        if self.method == "spectral":
            V, inverse_eigenvalues = self._eigenvectors, 1.0 / self._eigenvalues
            columns: npt.NDArray[np.float64] = V @ (inverse_eigenvalues[:, None] * V[dofs].T)
            return columns
        # K⁺ e = P G P e, with P = I − QQᵀ and G the grounded inverse padded with zeros.
        projected = -Q @ Q[dofs].T
        projected[dofs, np.arange(len(dofs))] += 1.0
        grounded = np.zeros_like(projected)
        grounded[self._free] = self._solve_free(projected[self._free])
        return grounded - Q @ (Q.T @ grounded)

    def load_deflection(self, load: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """D = K⁺ L (n·d,), metres, for a body load L (n·d,), newtons: the D of (5.6).

        The deflection of the free body under the self-equilibrated part P L of the load (K⁺ = K⁺P).
        Sparse method: one solve per distinct load, cached (the last `LOAD_CACHE_SIZE` loads).
        """
        load = self.check_load(load)
        key = hashlib.blake2b(load.tobytes(), digest_size=16).hexdigest()
        if key not in self._deflections:
            if self.method == "spectral":
                V = self._eigenvectors
                deflection = V @ ((V.T @ load) / self._eigenvalues)
            else:
                projected = load - self.rigid_modes @ (self.rigid_modes.T @ load)
                grounded = np.zeros_like(projected)
                grounded[self._free] = self._solve_free(projected[self._free])
                deflection = grounded - self.rigid_modes @ (self.rigid_modes.T @ grounded)
            if len(self._deflections) >= LOAD_CACHE_SIZE:
                self._deflections.pop(next(iter(self._deflections)))
            deflection.setflags(write=False)
            self._deflections[key] = deflection
        return self._deflections[key]

    def check_load(self, load: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Validated flat body load (n·d,) float, newtons, from an (n·d,) or (n, d) array."""
        array = np.asarray(load, dtype=float)
        size = self.n_nodes * self.dimension
        if array.shape not in ((size,), (self.n_nodes, self.dimension)):
            raise ValueError(f"load must have shape ({size},) or ({self.n_nodes}, {self.dimension}), got {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError("load: entries must be finite")
        return array.ravel()

    # ----------------------------------------------------------------- reduction
    def contact_dofs(self, contact_nodes: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        """DOF indices (d·m,) of the contact nodes, node-major."""
        contact_nodes = check_contact_nodes(contact_nodes, self.n_nodes)
        dofs: npt.NDArray[np.int64] = (self.dimension * contact_nodes[:, None] + np.arange(self.dimension)).ravel()
        return dofs

    def blocks(self, contact_nodes: npt.NDArray[np.int64]) -> ContactBlocks:
        """A, B, C, E, H of (3.8)–(3.9) for the contact nodes in the order given (recent sets are cached).

        Sparse method: a set that differs from a cached one by a few nodes is derived from it by
        updating M⁻¹ (`_derived_blocks`, O(m²) per node instead of O(m³)); after
        `MAX_DERIVED_CHANGES` such changes a set is recomputed afresh.
        """
        contact_nodes = check_contact_nodes(contact_nodes, self.n_nodes)
        key = contact_nodes.tobytes()
        blocks = self._recent_blocks.pop(key, None)
        if blocks is None:
            derived = self._derived_blocks(contact_nodes) if self.method == "sparse" else None
            if derived is None:
                blocks, changes = self._reduce(contact_nodes), 0
            else:
                blocks, changes = derived
            if len(self._recent_blocks) >= BLOCK_CACHE_SIZE:
                oldest = next(iter(self._recent_blocks))
                del self._recent_blocks[oldest], self._block_changes[oldest]
            self._block_changes[key] = changes
        self._recent_blocks[key] = blocks
        return blocks

    def _reduce(self, contact_nodes: npt.NDArray[np.int64]) -> ContactBlocks:
        dofs = self.contact_dofs(contact_nodes)
        A = self.flexibility_block(dofs, dofs)
        A = 0.5 * (A + A.T)
        B = self.rigid_modes[dofs]
        _check_rank(B)
        if self.method == "spectral":
            C, E, H = _invert_bordered(A, B)
        else:
            C, E, H = _schur_reduce(A, B)
        return _frozen_blocks(contact_nodes, A, B, C, E, H)

    def _derived_blocks(self, contact_nodes: npt.NDArray[np.int64]) -> tuple[ContactBlocks, int] | None:
        """Blocks of `contact_nodes` updated from the cached set nearest to it, with the changes so far; None if none is near.

        M⁻¹ = [[C, E], [Eᵀ, H]] of the cached set loses the rows and columns R of removed nodes by
        the Schur complement M⁻¹_KK − M⁻¹_KR (M⁻¹_RR)⁻¹ M⁻¹_RK (the inverse of M without R), and gains
        those J of added nodes by the bordering formula with U = [K⁺_cJ; Q_Jᵀ] and
        S = K⁺_JJ − Uᵀ M⁻¹ U: [[M⁻¹ + M⁻¹U S⁻¹ UᵀM⁻¹, −M⁻¹U S⁻¹], [−S⁻¹UᵀM⁻¹, S⁻¹]].
        """
        m = len(contact_nodes)
        base, base_key, fewest = None, None, max(1, m // 8) + 1
        wanted = set(contact_nodes.tolist())
        for key, cached in self._recent_blocks.items():
            have = cached.contact_nodes
            if abs(len(have) - m) >= fewest:
                continue
            changes = len(have) + m - 2 * len(wanted.intersection(have.tolist()))
            if changes < fewest and self._block_changes[key] + changes <= MAX_DERIVED_CHANGES:
                base, base_key, fewest = cached, key, changes
        if base is None or base_key is None:
            return None
        dofs = self.contact_dofs(contact_nodes)
        B = self.rigid_modes[dofs]
        _check_rank(B)
        r, contact = B.shape[1], len(dofs)
        have_dofs = self.contact_dofs(base.contact_nodes)
        where = {int(dof): k for k, dof in enumerate(have_dofs)}
        old = np.array([where.get(int(dof), -1) for dof in dofs], dtype=np.int64)  # row in the base, or −1 if added
        kept_at, added_at = np.flatnonzero(old >= 0), np.flatnonzero(old < 0)
        removed = np.setdiff1d(np.arange(len(have_dofs)), old[kept_at])
        # M⁻¹ of the base = [[C, E], [Eᵀ, H]]; keep its kept rows (in the new order) and rigid rows.
        inverse = _bordered_inverse(base)
        keep = np.concatenate([old[kept_at], len(have_dofs) + np.arange(r)])
        kept = _take(inverse, keep)
        if len(removed):
            coupling = inverse[np.ix_(keep, removed)]
            _add_product(kept, -coupling, np.linalg.solve(inverse[np.ix_(removed, removed)], coupling.T).T)
        flexibility = np.empty((contact, contact))
        _put(flexibility, kept_at, _take(base.A, old[kept_at]))
        result = np.empty((contact + r, contact + r))
        at = np.concatenate([kept_at, contact + np.arange(r)])  # where the rows of `kept` go
        if len(added_at):
            added = dofs[added_at]
            cross, own = self.flexibility_block(dofs[kept_at], added), self.flexibility_block(added, added)
            own = 0.5 * (own + own.T)
            flexibility[np.ix_(kept_at, added_at)] = cross
            flexibility[np.ix_(added_at, kept_at)] = cross.T
            flexibility[np.ix_(added_at, added_at)] = own
            U = np.vstack([cross, self.rigid_modes[added].T])
            inverse_U = kept @ U
            S_inverse = np.linalg.inv(own - U.T @ inverse_U)
            S_inverse = 0.5 * (S_inverse + S_inverse.T)
            correction = inverse_U @ S_inverse
            _add_product(kept, correction, inverse_U)
            result[np.ix_(at, added_at)] = -correction
            result[np.ix_(added_at, at)] = -correction.T
            result[np.ix_(added_at, added_at)] = S_inverse
        _put(result, at, kept)
        if not np.all(np.isfinite(result)):
            return None
        C, E, H = result[:contact, :contact], result[:contact, contact:], result[contact:, contact:]
        return _frozen_blocks(contact_nodes, flexibility, B, C, E, H), self._block_changes[base_key] + fewest

    def reduced_stiffness(self, contact_nodes: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        """The reduced stiffness C (d·m, d·m) of (3.9), N/m, rows in the order of `contact_nodes`."""
        return self.blocks(contact_nodes).C

    def solve(
        self,
        contact_nodes: npt.NDArray[np.int64],
        contact_displacements: npt.NDArray[np.float64],
        load: npt.NDArray[np.float64] | None = None,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Deformation under specified contact displacements (3.10; with a load, 5.6–5.10).

        contact_displacements: (m, d) float, metres. load: optional external body force on the
        nodes, (n·d,) or (n, d) float, newtons (e.g. `fem.gravity_loads`). Returns
        `(displacements (n, d) metres, contact_forces (m, d) newtons)`, the forces being those the
        fingers and supports exert on the object: with a load they balance it (Σ f̄ = −Σ L, and
        the moments too) and K Δ = F + L.
        """
        blocks = self.blocks(contact_nodes)
        m = len(blocks.contact_nodes)
        delta = np.asarray(contact_displacements, dtype=float)
        if delta.shape != (m, self.dimension):
            raise ValueError(f"contact_displacements must have shape ({m}, {self.dimension}), got {delta.shape}")
        if not np.all(np.isfinite(delta)):
            raise ValueError("contact_displacements must be finite")
        field, forces = self.deformation(blocks, delta.ravel(), load)
        return field, forces.reshape(m, self.dimension)

    def deformation(
        self, blocks: ContactBlocks, contact_displacements: npt.NDArray[np.float64], load: npt.NDArray[np.float64] | None = None
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Field (n, d) and contact forces (d·m,) for flat contact displacements δ̄ (d·m,), metres.

        Without a load: f̄ = C δ̄, β = Eᵀ δ̄ and δ = K⁺[:, c] f̄ + Q β (3.10). With a body load L
        (n·d,), newtons: f̄ = C(δ̄ − D̄) − E QᵀL, b = Eᵀ(δ̄ − D̄) − H QᵀL and
        Δ = K⁺[:, c] f̄ + D + Q b with D = K⁺L (5.6–5.10; see the module docstring for the sign).
        """
        dofs = self.contact_dofs(blocks.contact_nodes)
        if load is None:
            forces = blocks.C @ contact_displacements
            beta = blocks.E.T @ contact_displacements
            field = self.apply_flexibility(dofs, forces) + self.rigid_modes @ beta
            return field.reshape(self.n_nodes, self.dimension), forces
        load = self.check_load(load)
        deflection = self.load_deflection(load)
        rigid_load = self.rigid_modes.T @ load
        relative = contact_displacements - deflection[dofs]
        forces = blocks.C @ relative - blocks.E @ rigid_load
        beta = blocks.E.T @ relative - blocks.H @ rigid_load
        field = self.apply_flexibility(dofs, forces) + deflection + self.rigid_modes @ beta
        return field.reshape(self.n_nodes, self.dimension), forces


def check_contact_nodes(contact_nodes: npt.NDArray[np.int64], n_nodes: int, minimum: int = 2) -> npt.NDArray[np.int64]:
    """Validated (m,) int64 contact node ids: at least `minimum`, no repeats, each in [0, n_nodes)."""
    array = np.asarray(contact_nodes)
    if array.ndim != 1:
        raise ValueError(f"contact_nodes must be a 1-D list of node ids, got shape {array.shape}")
    if len(array) < minimum:
        raise ValueError(f"contact_nodes: need at least {minimum} contact nodes, got {len(array)}")
    if not np.issubdtype(array.dtype, np.integer):
        if not np.all(np.isfinite(array.astype(float))) or np.any(array != np.round(array)):
            raise ValueError("contact_nodes must be integer node ids")
        array = array.astype(np.int64)
    array = array.astype(np.int64)
    if array.min() < 0 or array.max() >= n_nodes:
        bad = int(array[(array < 0) | (array >= n_nodes)][0])
        raise ValueError(f"contact_nodes: node id {bad} is out of range [0, {n_nodes - 1}]")
    unique, counts = np.unique(array, return_counts=True)
    if np.any(counts > 1):
        raise ValueError(f"contact_nodes: node {int(unique[counts > 1][0])} is repeated")
    return array


def grounding_dofs(nodes: npt.NDArray[np.float64], modes: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """r DOFs (sorted) whose pinning removes every rigid motion, chosen well-conditioned.

    Candidates are the DOFs of a few mutually distant nodes; pivoted QR on their rigid-mode rows
    picks r of them with Q[pinned] as well conditioned as possible, so K grounded there is
    positive definite.
    """
    n, d = nodes.shape
    centroid = nodes.mean(axis=0)
    first = int(np.argmax(np.linalg.norm(nodes - centroid, axis=1)))
    second = int(np.argmax(np.linalg.norm(nodes - nodes[first], axis=1)))
    axis = nodes[second] - nodes[first]
    offsets = nodes - nodes[first]
    off_line = offsets - np.outer(offsets @ axis, axis) / (axis @ axis)
    third = int(np.argmax(np.linalg.norm(off_line, axis=1)))
    candidates = (d * np.array(sorted({first, second, third}))[:, None] + np.arange(d)).ravel()
    _, _, pivots = sla.qr(modes[candidates].T, pivoting=True, mode="economic")
    pinned = np.sort(candidates[pivots[: modes.shape[1]]])
    singular = np.linalg.svd(modes[pinned], compute_uv=False)
    if singular[-1] <= 1e-8 * singular[0]:
        raise ValueError("nodes: cannot ground the rigid motions (are all nodes collinear?)")
    return pinned


def _check_rank(B: npt.NDArray[np.float64]) -> None:
    """Raise ValueError unless the contact rows B of the rigid modes have full column rank (Theorem 5.3.1)."""
    r = B.shape[1]
    singular = np.linalg.svd(B, compute_uv=False)
    if singular[-1] <= 1e-10 * singular[0]:
        raise ValueError(
            "contact_nodes: the contact set does not fix the rigid motions "
            f"(rank of B is {int(np.sum(singular > 1e-10 * singular[0]))} < {r}; "
            "in 3D the contact nodes must not be collinear, Theorem 5.3.1)"
        )


def _runs(index: npt.NDArray[np.int64]) -> list[tuple[int, int, int]]:
    """Maximal runs of consecutive values in `index`: (position, first value, length)."""
    if not len(index):
        return []
    breaks = np.flatnonzero(np.diff(index) != 1) + 1
    starts = np.concatenate([[0], breaks])
    lengths = np.diff(np.concatenate([starts, [len(index)]]))
    return [(int(s), int(index[s]), int(n)) for s, n in zip(starts, lengths)]


def _take(matrix: npt.NDArray[np.float64], index: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """matrix[np.ix_(index, index)], by block copies when `index` is a few runs (as after one node leaves)."""
    runs = _runs(index)
    if len(runs) > 8:
        return matrix[np.ix_(index, index)]
    out = np.empty((len(index), len(index)))
    for i, a, n in runs:
        for j, b, k in runs:
            out[i : i + n, j : j + k] = matrix[a : a + n, b : b + k]
    return out


def _put(matrix: npt.NDArray[np.float64], index: npt.NDArray[np.int64], values: npt.NDArray[np.float64]) -> None:
    """matrix[np.ix_(index, index)] = values, by block copies when `index` is a few runs."""
    runs = _runs(index)
    if len(runs) > 8:
        matrix[np.ix_(index, index)] = values
        return
    for i, a, n in runs:
        for j, b, k in runs:
            matrix[a : a + n, b : b + k] = values[i : i + n, j : j + k]


def _add_product(matrix: npt.NDArray[np.float64], left: npt.NDArray[np.float64], right: npt.NDArray[np.float64]) -> None:
    """matrix += left @ rightᵀ in place (a BLAS rank-k update, no (n, n) temporary); matrix C-contiguous."""
    if not matrix.flags.c_contiguous:
        matrix += left @ right.T
        return
    # matrixᵀ is Fortran-contiguous: update it as matrixᵀ += right @ leftᵀ.
    dgemm(1.0, right, left, beta=1.0, c=matrix.T, trans_b=True, overwrite_c=True)


def _bordered_inverse(blocks: ContactBlocks) -> npt.NDArray[np.float64]:
    """M⁻¹ = [[C, E], [Eᵀ, H]] of a contact set: the array C, E and H are views of when they were derived."""
    base = blocks.C.base
    size = len(blocks.C) + blocks.H.shape[0]
    if base is not None and base.shape == (size, size) and blocks.E.base is base and blocks.H.base is base:
        return base
    return np.block([[blocks.C, blocks.E], [blocks.E.T, blocks.H]])


def _frozen_blocks(
    contact_nodes: npt.NDArray[np.int64],
    A: npt.NDArray[np.float64],
    B: npt.NDArray[np.float64],
    C: npt.NDArray[np.float64],
    E: npt.NDArray[np.float64],
    H: npt.NDArray[np.float64],
) -> ContactBlocks:
    for array in (contact_nodes, A, B, C, E, H):
        array.setflags(write=False)
    return ContactBlocks(contact_nodes=contact_nodes, A=A, B=B, C=C, E=E, H=H)


def _invert_bordered(
    A: npt.NDArray[np.float64], B: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """C, E and H as blocks of M⁻¹, M = [[A, B], [Bᵀ, 0]] inverted densely (3.8)–(3.9), (5.8)–(5.9)."""
    size, r = B.shape
    M = np.block([[A, B], [B.T, np.zeros((r, r))]])
    M_inverse = np.linalg.inv(M)
    C = M_inverse[:size, :size]
    H = M_inverse[size:, size:]
    return 0.5 * (C + C.T), M_inverse[:size, size:], 0.5 * (H + H.T)


def _schur_reduce(
    A: npt.NDArray[np.float64], B: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """C = A⁻¹ − A⁻¹B S⁻¹BᵀA⁻¹, E = A⁻¹B S⁻¹ and H = −S⁻¹ with S = BᵀA⁻¹B: the same blocks, via Cholesky of A."""
    factor = sla.cho_factor(A)
    A_inverse_B = sla.cho_solve(factor, B)
    S = B.T @ A_inverse_B
    E = sla.solve(S, A_inverse_B.T, assume_a="pos").T
    A_inverse = sla.cho_solve(factor, np.eye(len(A)))
    C = A_inverse - A_inverse_B @ E.T
    H = -sla.solve(S, np.eye(len(S)), assume_a="pos")
    return 0.5 * (C + C.T), E, 0.5 * (H + H.T)
