"""What the planar engine works on and returns: the bodies, the problem, the state at one parameter value, the run's outcome."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from solver.arrays import BoolArray, FloatArray, IntArray
from solver.contact.engine import Body, ContactEvent
from solver.reduced import ContactReduction
from solver.tips import TipShape

Velocities = FloatArray | Callable[["ContactState"], FloatArray]


@dataclass(frozen=True, eq=False)
class ContactProblem:
    """What stays fixed during a grasp: the factored object, candidate boundary nodes, the bodies."""

    reduction: ContactReduction
    boundary: IntArray
    bodies: tuple[Body[TipShape | None], ...]

    @property
    def rest(self) -> FloatArray:
        return self.reduction.nodes

    def body_index(self, name: str) -> int:
        return [body.name for body in self.bodies].index(name)


@dataclass(frozen=True, eq=False)
class ContactState:
    """The grasp at one parameter value.

    centers: (f, 2) tip centres (reference points), metres, scene frame
    nodes: (m,) contact node ids; body: (m,) index of the body each touches
    sliding: (m,) bool; slip_sign: (m,) ±1 for sliding nodes (sign of dλ/dρ), 0 when sticking
    relative: (m, 2) position of each contact node relative to its body's centre, metres
    forces: (m, 2) force each body exerts on each contact node, newtons
    displacements: (n, 2) nodal displacement field, metres
    """

    parameter: float
    centers: FloatArray
    nodes: IntArray
    body: IntArray
    sliding: BoolArray
    slip_sign: FloatArray
    relative: FloatArray
    forces: FloatArray
    displacements: FloatArray

    def contacts_of(self, body: int) -> IntArray:
        nodes: IntArray = self.nodes[self.body == body]
        return nodes

    def all_sliding(self, body: int) -> bool:
        """True when the body touches the object and every one of its contact nodes slides."""
        mine = self.body == body
        return bool(np.any(mine) and np.all(self.sliding[mine]))

    def body_force(self, body: int) -> FloatArray:
        """Total force (2,) the body exerts on the object, newtons."""
        total: FloatArray = self.forces[self.body == body].sum(axis=0)
        return total


@dataclass(frozen=True, eq=False)
class Advance:
    """The outcome of `advance`.

    frames: the start, the state after each event time (simultaneous and cascading events share
    one frame) and the end; frame_events[k]: indices into `events` of frame k; frame_work[k]: (f,)
    work (4.12) done by each body from the start up to frame k, J; work = frame_work[-1].
    """

    state: ContactState
    events: tuple[ContactEvent, ...]
    frames: tuple[ContactState, ...]
    frame_events: tuple[tuple[int, ...], ...]
    frame_work: tuple[FloatArray, ...]
    work: FloatArray
    stopped: str | None
