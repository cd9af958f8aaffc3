"""What the solid engine works on and returns: the problem, the state at one parameter value, the run's outcome."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.arrays import BoolArray, FloatArray, IntArray
from solver.contact.engine import Body, ContactEvent
from solver.contact.fields import DeferredField
from solver.reduced import ContactReduction
from solver.tips3d import ContactShape


@dataclass(frozen=True, eq=False)
class SolidProblem:
    """What stays fixed: the factored solid, its candidate contact nodes, the bodies and the load.

    candidates: (s,) surface node ids that may come into contact; load: (3n,) body force, N.
    """

    reduction: ContactReduction
    candidates: IntArray
    bodies: tuple[Body[ContactShape], ...]
    load: FloatArray

    def __post_init__(self) -> None:
        for body in self.bodies:
            if body.shape is None or not np.isfinite(body.mu):
                raise ValueError(f"body {body.name}: a solid's contact body needs a shape and a finite mu, got {body.shape}, {body.mu}")

    @property
    def rest(self) -> FloatArray:
        return self.reduction.nodes


@dataclass(frozen=True, eq=False)
class SolidState:
    """The solid and its contacts at one parameter value.

    load_factor: λ, the fraction of the load applied
    centers: (b, 3) body reference points (tip centres; a point of the table plane), metres
    nodes: (m,) contact node ids; body: (m,) index of the body each touches
    slip_dofs: (m,) 0 sticking, 1 sliding under Coulomb friction, 2 sliding frictionlessly
    slip_basis: (m, 2, 3) of a slider, the two orthonormal tangents of its body's surface at its
        position: the axes of its two slip coordinates (zero rows for sticking nodes)
    relative: (m, 3) node position relative to its body's reference point, metres
    forces: (m, 3) force each body exerts on each contact node, newtons
    displacement_field: the (n, 3) nodal displacement field, metres, or the engine's recipe for it
    (`DeferredField`), evaluated on first use of `displacements`; the frames `advance_solid`
    returns are evaluated together, in a few matrix products instead of one per frame.
    slip_velocities: (m, 3) each slider's velocity relative to its body, metres per unit parameter:
        for a frictional slider its slip rate along the slip direction ŝ of the step that ended
        here (zero for sticking nodes; None where the engine has not computed it)
    """

    parameter: float
    load_factor: float
    centers: FloatArray
    nodes: IntArray
    body: IntArray
    slip_dofs: IntArray
    slip_basis: FloatArray
    relative: FloatArray
    forces: FloatArray
    displacement_field: FloatArray | DeferredField
    slip_velocities: FloatArray | None = None

    @property
    def displacements(self) -> FloatArray:
        """(n, 3) nodal displacement field, metres."""
        field = self.displacement_field
        return field.evaluate() if isinstance(field, DeferredField) else field

    @property
    def sliding(self) -> BoolArray:
        return self.slip_dofs > 0

    def contacts_of(self, body: int) -> IntArray:
        nodes: IntArray = self.nodes[self.body == body]
        return nodes

    def all_sliding(self, body: int) -> bool:
        """True when the body touches the solid and every one of its contact nodes slides."""
        mine = self.body == body
        return bool(np.any(mine) and np.all(self.slip_dofs[mine] > 0))

    def body_force(self, body: int) -> FloatArray:
        """Total force (3,) the body exerts on the solid, newtons."""
        total: FloatArray = self.forces[self.body == body].sum(axis=0)
        return total


@dataclass(frozen=True, eq=False)
class SolidAdvance:
    """The outcome of `advance_solid`: final state, events, frames (start, one per event time, end)."""

    state: SolidState
    events: tuple[ContactEvent, ...]
    frames: tuple[SolidState, ...]
    frame_events: tuple[tuple[int, ...], ...]
    stopped: str | None


class _Underconstrained(Exception):
    """The contact set does not fix the rigid motions (raised from ContactReduction.blocks)."""
