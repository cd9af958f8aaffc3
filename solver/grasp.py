"""Squeeze grasps and Algorithm 1 (thesis §4.3): resisting a translating adversary under friction.

Fingers are indexed in a `ContactProblem` as F1 = 0, F2 = 1 and the adversary A = 2.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from solver.contact.engine import AdvanceStopped
from solver.contact.planar import advance
from solver.contact.planar_state import Advance, ContactProblem, ContactState
from solver.resistance import ResistanceKind, finger_selection, optimal_resistance

F1, F2, ADVERSARY = 0, 1, 2
ResistanceStrategy = Literal["stable", "pure", "arbitrary"]


class UnresistibleError(AdvanceStopped):
    """No translation of F1 and F2 meets the resistance constraint for the current contact sets."""


def outward_normal(nodes: npt.NDArray[np.float64], boundary: npt.NDArray[np.int64], node: int) -> npt.NDArray[np.float64]:
    """Outward unit normal (2,) of the boundary at `node`: the normal of the chord of its two neighbours.

    nodes: (n, 2) current node positions, metres; boundary: counter-clockwise loop.
    """
    loop = boundary.tolist()
    k = loop.index(node)
    chord = nodes[loop[(k + 1) % len(loop)]] - nodes[loop[k - 1]]
    normal = np.array([chord[1], -chord[0]])
    unit_normal: npt.NDArray[np.float64] = normal / np.linalg.norm(normal)
    return unit_normal


def touching_center(nodes: npt.NDArray[np.float64], boundary: npt.NDArray[np.int64], node: int, radius: float) -> npt.NDArray[np.float64]:
    """Centre (2,) of a circular tip of `radius` touching the boundary at `node` from outside."""
    center: npt.NDArray[np.float64] = nodes[node] + radius * outward_normal(nodes, boundary, node)
    return center


def stable_resistance_velocities(
    problem: ContactProblem, state: ContactState, a_unit: npt.NDArray[np.float64], kind: ResistanceKind
) -> npt.NDArray[np.float64]:
    """(3, 2) velocities of F1, F2, A per unit adversary translation: ψ1, ψ2 of eq. 4.13, then â.

    Every contact node, sticking or sliding, is treated as moving with its finger (4.13), and ψ1, ψ2
    are the fixed-segment optimal resistance (§4.2) to the unit translation â.
    """
    I, J, K = (state.contacts_of(k).tolist() for k in (F1, F2, ADVERSARY))
    if not (I and J and K):
        raise UnresistibleError("every finger needs a contact to compute the resistance")
    result = optimal_resistance(problem.reduction, I, J, K, a_unit, kind)
    if not result.resistible:
        raise UnresistibleError(f"the adversary cannot be resisted with contact sets I={I}, J={J}, K={K}")
    return np.array([result.d1, result.d2, a_unit])


def arbitrary_resistance_velocities(
    problem: ContactProblem, state: ContactState, a_unit: npt.NDArray[np.float64], f2_direction: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """(3, 2) velocities with F2 along the given direction and d1 from the stable condition (§4.4).

    Unknowns d1 (2) and the F2 speed λ: Bᵀ(d1 on I, λ ê2 on J, â on K) = 0 — three equations.
    """
    I, J, K = (state.contacts_of(k).tolist() for k in (F1, F2, ADVERSARY))
    if not (I and J and K):
        raise UnresistibleError("every finger needs a contact to compute the resistance")
    nodes = np.concatenate([I, J, K]).astype(np.int64)
    B = problem.reduction.rigid_modes[problem.reduction.contact_dofs(nodes)]
    selection = finger_selection((len(I), len(J), len(K)), 2)
    e2 = f2_direction / np.linalg.norm(f2_direction)
    columns = np.column_stack([selection[:, 0], selection[:, 1], selection[:, 2:4] @ e2])
    system = B.T @ columns
    rhs = -B.T @ (selection[:, 4:] @ a_unit)
    if np.linalg.matrix_rank(system) < 3:
        raise UnresistibleError("F2's direction is incompatible with a stable resistance for these contacts")
    d1x, d1y, speed = np.linalg.solve(system, rhs)
    if speed < 0:
        raise UnresistibleError(f"a stable resistance would move F2 against its given direction ({e2[0]:.3f}, {e2[1]:.3f})")
    return np.array([[d1x, d1y], speed * e2, a_unit])


@dataclass(frozen=True, eq=False)
class ResistanceRun:
    """Algorithm 1's outcome: status "resisted" or "failed", the reason, and the engine's record."""

    status: str
    reason: str
    advance: Advance


def resist_adversary(
    problem: ContactProblem,
    state: ContactState,
    a: npt.NDArray[np.float64],
    strategy: ResistanceStrategy = "stable",
    f2_direction: npt.NDArray[np.float64] | None = None,
    **engine: Any,
) -> ResistanceRun:
    """Algorithm 1: A translates by a (metres) from `state`; F1, F2 resist, re-planned after every event.

    The parameter is A's travelled distance. Stops with "resisted" when A completes a, starts to
    slip (all its contacts slide) or loses contact; "failed" when all contacts of F1 or of F2 slide
    or one of them loses contact, or when no resisting translation exists.
    """
    a = np.asarray(a, dtype=float)
    distance = float(np.linalg.norm(a))
    if not (np.all(np.isfinite(a)) and distance > 0):
        raise ValueError(f"a must be a finite non-zero translation, got {a}")
    a_unit = a / distance
    if strategy == "arbitrary":
        if f2_direction is None:
            raise ValueError("f2_direction is required for the arbitrary strategy")
        direction = np.asarray(f2_direction, dtype=float)
        velocities = lambda s: arbitrary_resistance_velocities(problem, s, a_unit, direction)  # noqa: E731
    elif strategy in ("stable", "pure"):
        velocities = lambda s: stable_resistance_velocities(problem, s, a_unit, strategy)  # noqa: E731
    else:
        raise ValueError(f"strategy must be 'stable', 'pure' or 'arbitrary', got {strategy!r}")

    def stop(current: ContactState) -> str | None:
        for finger, name in ((F1, "F1"), (F2, "F2")):
            if len(current.contacts_of(finger)) == 0:
                return f"{name} lost contact"
            if current.all_sliding(finger):
                return f"all contacts of {name} slide"
        if len(current.contacts_of(ADVERSARY)) == 0:
            return "A lost contact"
        if current.all_sliding(ADVERSARY):
            return "A slips"
        return None

    run = advance(problem, state, distance, velocities, stop=stop, **engine)
    if run.stopped is None:
        return ResistanceRun("resisted", "A completed its translation", run)
    resisted = run.stopped.startswith("A ")
    return ResistanceRun("resisted" if resisted else "failed", run.stopped, run)
