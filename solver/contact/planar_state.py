"""What the planar engine works on and returns: the fingers, the problem, the state at one parameter value, the run's outcome."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from solver.reduced import ContactReduction
from solver.tips import TipShape
from solver.contact.engine import ContactEvent


Velocities = np.ndarray | Callable[["ContactState"], np.ndarray]


@dataclass(frozen=True)
class FingerModel:
    """A rigid finger: its tip shape and Coulomb friction coefficient μ (np.inf: never slides).

    tip=None makes a bonded support: its nodes never slide and never release (glue).
    """

    name: str
    tip: TipShape | None
    mu: float = 0.0

    def __post_init__(self) -> None:
        if not (self.mu >= 0.0):  # also refuses NaN
            raise ValueError(f"mu of finger {self.name} must be >= 0, got {self.mu}")

    @property
    def bonded(self) -> bool:
        return self.tip is None


@dataclass(frozen=True, eq=False)
class ContactProblem:
    """What stays fixed during a grasp: the factored object, candidate boundary nodes, the fingers."""

    reduction: ContactReduction
    boundary: np.ndarray
    fingers: tuple[FingerModel, ...]

    @property
    def rest(self) -> np.ndarray:
        return self.reduction.nodes

    def finger_index(self, name: str) -> int:
        return [finger.name for finger in self.fingers].index(name)


@dataclass(frozen=True, eq=False)
class ContactState:
    """The grasp at one parameter value.

    centers: (f, 2) tip centres (reference points), metres, scene frame
    nodes: (m,) contact node ids; finger: (m,) index of the finger each touches
    sliding: (m,) bool; slip_sign: (m,) ±1 for sliding nodes (sign of dλ/dρ), 0 when sticking
    relative: (m, 2) position of each contact node relative to its finger's centre, metres
    forces: (m, 2) force each finger exerts on each contact node, newtons
    displacements: (n, 2) nodal displacement field, metres
    """

    parameter: float
    centers: np.ndarray
    nodes: np.ndarray
    finger: np.ndarray
    sliding: np.ndarray
    slip_sign: np.ndarray
    relative: np.ndarray
    forces: np.ndarray
    displacements: np.ndarray

    def contacts_of(self, finger: int) -> np.ndarray:
        return self.nodes[self.finger == finger]

    def all_sliding(self, finger: int) -> bool:
        """True when the finger touches the object and every one of its contact nodes slides."""
        mine = self.finger == finger
        return bool(np.any(mine) and np.all(self.sliding[mine]))

    def finger_force(self, finger: int) -> np.ndarray:
        """Total force (2,) the finger exerts on the object, newtons."""
        return self.forces[self.finger == finger].sum(axis=0)


@dataclass(frozen=True, eq=False)
class Advance:
    """The outcome of `advance`.

    frames: the start, the state after each event time (simultaneous and cascading events share
    one frame) and the end; frame_events[k]: indices into `events` of frame k; frame_work[k]: (f,)
    work (4.12) done by each finger from the start up to frame k, J; work = frame_work[-1].
    """

    state: ContactState
    events: tuple[ContactEvent, ...]
    frames: tuple[ContactState, ...]
    frame_events: tuple[tuple[int, ...], ...]
    frame_work: tuple[np.ndarray, ...]
    work: np.ndarray
    stopped: str | None
