"""What depends only on the contact node set (blocks, load terms, the watched free nodes' rows), cached per run."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.arrays import FloatArray, IntArray
from solver.contact.solid_state import SolidProblem, _Underconstrained
from solver.reduced import ContactBlocks, ContactReduction


@dataclass(frozen=True, eq=False)
class _Configuration:
    """What depends only on the ordered contact node set, shared by every interval with that set.

    blocks: C, E, H of (5.8)–(5.9); dofs: (3m,) contact DOFs; load_forces (3m,) N and load_modes
    (r,): the forces −(C D̄ + E QᵀL) and rigid-mode coefficients −(Eᵀ D̄ + H QᵀL) per unit load
    factor; deflection: D = K⁺L (3n,), m. free: (s,) candidate nodes not in contact, with the rows
    at their DOFs of K⁺[:, dofs] (3s, 3m) m/N, of Q (3s, r) and of D (3s,), and their rest
    positions (s, 3): a free node moves by K⁺ f̄ + λD + Q b (5.6), never through an (s, m) stiffness.
    """

    blocks: ContactBlocks
    dofs: IntArray
    load_forces: FloatArray
    load_modes: FloatArray
    deflection: FloatArray
    free: IntArray
    free_flexibility: FloatArray
    free_modes: FloatArray
    free_deflection: FloatArray
    free_rest: FloatArray


def _configuration(problem: SolidProblem, nodes: IntArray, watch: IntArray | None = None) -> _Configuration:
    """The configuration of contact `nodes`; A events are looked for among `watch` (default: every candidate)."""
    red: ContactReduction = problem.reduction
    try:
        blocks = red.blocks(nodes)
    except ValueError as error:
        raise _Underconstrained(str(error)) from None
    dofs = red.contact_dofs(nodes)
    deflection = red.load_deflection(problem.load)
    rigid_load = red.rigid_modes.T @ problem.load
    free = np.setdiff1d(problem.candidates if watch is None else watch, nodes)
    free_dofs = (3 * free[:, None] + np.arange(3)).ravel()
    return _Configuration(
        blocks=blocks,
        dofs=dofs,
        load_forces=-(blocks.C @ deflection[dofs] + blocks.E @ rigid_load),
        load_modes=-(blocks.E.T @ deflection[dofs] + blocks.H @ rigid_load),
        deflection=deflection,
        free=free,
        free_flexibility=red.flexibility_block(free_dofs, dofs),
        free_modes=red.rigid_modes[free_dofs],
        free_deflection=deflection[free_dofs],
        free_rest=problem.rest[free],
    )


class _Configurations:
    """The last few `_Configuration`s of one engine run, by contact node order and watched nodes (C and D keep both)."""

    def __init__(self, problem: SolidProblem, size: int = 4) -> None:
        self.problem = problem
        self.size = size
        self._recent: dict[bytes, _Configuration] = {}

    def get(self, nodes: IntArray, watch: IntArray) -> _Configuration:
        key = np.asarray(nodes, dtype=np.int64).tobytes() + b"|" + np.asarray(watch, dtype=np.int64).tobytes()
        found = self._recent.pop(key, None)
        if found is None:
            found = _configuration(self.problem, nodes, watch)
            if len(self._recent) >= self.size:
                self._recent.pop(next(iter(self._recent)))
        self._recent[key] = found
        return found
