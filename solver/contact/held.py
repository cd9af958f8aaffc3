"""Contacts held where they are (the system of the lift test, §5.4.3), solved once, released one by one."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from solver.arrays import FloatArray, IntArray
from solver.contact.configuration import _configuration
from solver.contact.solid_frames import _candidate_points
from solver.contact.solid_interval import _Interval, _Snapshot, _state_at
from solver.contact.solid_state import SolidProblem, SolidState, _Underconstrained
from solver.contact.tolerances import TOLERANCES


@dataclass(frozen=True, eq=False)
class ContactSolution:
    """Forces and field with every contact node held where it is (5.6, 5.10).

    forces, normals: (m, 3) per contact node, N and unit; free_nodes: (s,) candidate nodes not in
    contact and free_points: (s, 3) their positions, m; displacements: (n, 3), m (None if not asked for).
    """

    forces: FloatArray
    normals: FloatArray
    free_nodes: IntArray
    free_points: FloatArray
    displacements: FloatArray | None


def contact_solution(problem: SolidProblem, state: SolidState) -> ContactSolution:
    """Solve with the state's contact nodes fixed at their current positions under its load factor.

    Raises ValueError when the contact set does not fix the rigid motions (Theorem 5.3.1).
    """
    held = HeldContacts(problem, state)
    free, points = held.free_points()
    return ContactSolution(held.forces, held.normals, free, points, held.displacements())


class HeldContacts:
    """The state's contact nodes held where they are under its load factor (5.6, 5.10; the system of
    the lift test, §5.4.3), solved once; then nodes can be released one by one.

    With x = (f̄, b) = M⁻¹ r the solution for the base set, releasing the nodes R (their forces
    become zero, the others keep their displacements) gives x' = x_K − M⁻¹_KR (M⁻¹_RR)⁻¹ x_R: the
    inverse of M without R's rows and columns is the Schur complement of M⁻¹_RR in M⁻¹, so each
    release costs O(m·r) instead of a new reduction. Raises ValueError when the contact set does
    not fix the rigid motions (Theorem 5.3.1).
    """

    def __init__(self, problem: SolidProblem, state: SolidState) -> None:
        m = len(state.nodes)
        held = replace(state, slip_dofs=np.zeros(m, dtype=np.int64), slip_basis=np.zeros((m, 2, 3)))
        try:
            configuration = _configuration(problem, state.nodes, np.zeros(0, dtype=np.int64))
        except _Underconstrained as error:
            raise ValueError(str(error)) from None
        self.state = state
        self.interval = _Interval(problem, held, np.zeros_like(state.centers), 0.0, configuration)
        self.snap = self.interval.snapshot(state.parameter)
        blocks = configuration.blocks
        self._inverse = np.block([[blocks.C, blocks.E], [blocks.E.T, blocks.H]])
        self._base = np.concatenate([self.snap.forces.ravel(), self.snap.modes])
        self._solution = self._base
        self.active = np.ones(m, dtype=bool)

    @property
    def nodes(self) -> IntArray:
        return self.state.nodes[self.active]

    @property
    def forces(self) -> FloatArray:
        """(a, 3) forces on the held (not released) nodes, N."""
        return self._solution[: 3 * len(self.active)].reshape(-1, 3)[self.active]

    @property
    def normals(self) -> FloatArray:
        return self.snap.normals[self.active]

    @property
    def relative(self) -> FloatArray:
        return self.state.relative[self.active]

    def release(self, node: int) -> None:
        """Let contact node `node` go (its force becomes zero; the others stay where they are)."""
        t = int(np.flatnonzero(self.state.nodes == node)[0])
        self.active[t] = False
        rigid = self.interval.problem.reduction.rigid_modes[(3 * self.nodes[:, None] + np.arange(3)).ravel()]
        singular = np.linalg.svd(rigid, compute_uv=False)
        if len(self.nodes) < 3 or singular[-1] <= TOLERANCES.rigid_rank * singular[0]:
            raise ValueError("contact_nodes: the contact set does not fix the rigid motions (Theorem 5.3.1)")
        released = (3 * np.flatnonzero(~self.active)[:, None] + np.arange(3)).ravel()
        holding = np.ones(len(self._base), dtype=bool)
        holding[released] = False
        kept = np.flatnonzero(holding)
        correction = self._inverse[np.ix_(kept, released)] @ np.linalg.solve(
            self._inverse[np.ix_(released, released)], self._base[released]
        )
        solution = np.zeros_like(self._base)
        solution[kept] = self._base[kept] - correction
        self._solution = solution

    def free_points(self) -> tuple[IntArray, FloatArray]:
        """Every free candidate (s,) — the released nodes included — and its position (s, 3), m, by one
        product with the candidate rows of K⁺."""
        return _candidate_points(self.interval, self._current_snapshot(), self.nodes)

    def displacements(self) -> FloatArray:
        """(n, 3) displacement field, m."""
        return _state_at(self.interval, self._current_snapshot()).displacements

    def _current_snapshot(self) -> _Snapshot:
        """The base snapshot with the current forces (released nodes at zero) and rigid-mode coefficients."""
        if self.active.all():
            return self.snap
        m = len(self.active)
        return replace(self.snap, forces=self._solution[: 3 * m].reshape(-1, 3), modes=self._solution[3 * m :])
