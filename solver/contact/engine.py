"""The event engine's shared skeleton: events, errors, the earliest of simultaneous roots, root finding."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Literal

import numpy as np
from scipy.optimize import brentq

if TYPE_CHECKING:
    from solver.tips import TipShape
    from solver.tips3d import ContactShape


EventType = Literal["A", "B", "C", "D"]


EVENT_ORDER = {"A": 0, "B": 1, "C": 2, "D": 3}


class AdvanceStopped(Exception):
    """Raised by a velocity callback to end `advance` cleanly; its message becomes `stopped`."""


class NonConvergenceError(RuntimeError):
    """The event engine could not make progress; names the node and event involved."""

    def __init__(self, message: str, node: int | None = None, event: str | None = None) -> None:
        super().__init__(message)
        self.node = node
        self.event = event


class ContactInvariantError(ValueError):
    """A contact state that breaks one of the engine's invariants (see `check_invariants`).

    invariant: "penetration", "tension", "cone", "off_cone", "slip_direction" or "equilibrium";
    violations: body name → node ids that break it (an empty tuple for the whole-body
    equilibrium, under the body name ""); body, nodes: the first entry; parameter: ρ of the state.
    """

    def __init__(self, message: str, invariant: str, violations: dict[str, tuple[int, ...]], parameter: float) -> None:
        super().__init__(message)
        self.invariant = invariant
        self.violations = dict(violations)
        self.body, self.nodes = next(iter(self.violations.items()), ("", ()))
        self.parameter = parameter


@dataclass(frozen=True)
class Body:
    """A rigid contact body (a fingertip, a finger's platen, the table): its shape and Coulomb coefficient μ.

    shape: the surface contact nodes stick to or slide on, in the body's frame: a planar
    `solver.tips.TipShape` or a solid `solver.tips3d.ContactShape`; None (planar engine only) makes
    a bonded support whose nodes never slide and never release (glue).
    mu: ≥ 0, 0 frictionless; np.inf (planar engine only): never slides.
    """

    name: str
    shape: TipShape | ContactShape | None
    mu: float = 0.0

    def __post_init__(self) -> None:
        if not (self.mu >= 0.0):  # also refuses NaN
            raise ValueError(f"mu of body {self.name} must be >= 0, got {self.mu}")

    @property
    def bonded(self) -> bool:
        return self.shape is None


@dataclass(frozen=True)
class ContactEvent:
    type: EventType
    body: str
    node: int
    parameter: float


def check_event_count(events: list, max_events: int) -> None:
    """The progress guarantee of both engines: more than `max_events` events raise NonConvergenceError."""
    if len(events) > max_events:
        last = events[-1]
        raise NonConvergenceError(
            f"more than {max_events} events (last: {last.type} at node {last.node}, parameter {last.parameter:.12g})",
            node=last.node,
            event=last.type,
        )


def _earliest(roots, tie: float):
    if not roots:
        return None, None
    first = min(root[0] for root in roots)
    together = sorted(
        {(kind, node, body) for rho, kind, node, body in roots if rho <= first + tie},
        key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]),
    )
    return together, first


def _root(function: Callable[[float], float], a: float, b: float, tolerance: float) -> float:
    """Brent's root in [a, b] of an event function positive at a and ≤ 0 at b (as sampled).

    Re-solving at b from another guess can move a value sampled at the round-off level to the
    other side of zero; the crossing is then at b itself.
    """
    if function(b) > 0:
        return b
    return brentq(function, a, b, xtol=tolerance, rtol=4 * np.finfo(float).eps)
