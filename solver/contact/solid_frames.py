"""The solid engine's per-frame invariants and the free candidates' positions and watch set."""

from __future__ import annotations

from typing import NoReturn

import numpy as np

from solver.arrays import FloatArray, IntArray
from solver.contact.engine import ContactEvent, ContactInvariantError, NonConvergenceError
from solver.contact.solid_interval import _Interval, _Snapshot
from solver.contact.solid_state import SolidProblem, SolidState
from solver.contact.tolerances import SOLID_INVARIANTS, TOLERANCES
from solver.reduced import ContactReduction


def check_frame(problem: SolidProblem, state: SolidState, interval: _Interval, snap: _Snapshot) -> None:
    """Raise `ContactInvariantError` unless `state` (made from `snap` of `interval`) is a mechanically
    valid frame: compressive normal forces, sticking forces inside the Coulomb cone, frictional
    sliders on it with their friction opposite their slip (f⊥ = −μ f_n ŝ, slip rate ≥ 0), no free
    candidate node inside a body, and equilibrium of the contact forces with the load (tolerances:
    `SOLID_INVARIANTS`)."""
    forces, normals = snap.forces, snap.normals
    scale = max(interval.force_scale, float(np.abs(forces).max()) if len(forces) else 0.0)
    bounds = SOLID_INVARIANTS
    tolerance, cone = bounds.force * scale, bounds.cone * scale
    f_n = np.einsum("ij,ij->i", forces, normals)
    tangential = forces - f_n[:, None] * normals
    size = np.linalg.norm(tangential, axis=1)
    mu, dofs = interval.mu, state.slip_dofs
    checks = {
        "tension": f_n < -tolerance,
        "cone": (dofs == 0) & (size > mu * f_n + tolerance),
        "off_cone": (dofs == 1) & (np.linalg.norm(tangential + (mu * f_n)[:, None] * snap.directions, axis=1) > cone),
        "slip_direction": (dofs == 1) & (snap.slip_rates * interval.length < -bounds.slip),
        "frictionless": (dofs == 2) & (size > cone),
    }
    for invariant, broken in checks.items():
        if np.any(broken):
            _invariant_error(problem, invariant, state.nodes[broken], state.body[broken], state.parameter)
    free, points = _candidate_points(interval, snap)
    centers = interval.centers(snap.rho)
    for k, body in enumerate(problem.bodies):
        inside = body.shape.gap(points - centers[k]) < -bounds.penetration * interval.size
        if np.any(inside):
            _invariant_error(problem, "penetration", free[inside], np.full(int(inside.sum()), k), state.parameter)
    rest = problem.rest - problem.rest.mean(axis=0)
    load = snap.load_factor * problem.load.reshape(-1, 3)
    net_force = forces.sum(axis=0) + load.sum(axis=0)
    net_moment = np.cross(rest[state.nodes], forces).sum(axis=0) + np.cross(rest, load).sum(axis=0)
    magnitude = np.abs(forces).sum() + np.abs(problem.load).sum()
    if (
        np.abs(net_force).max() > bounds.equilibrium * magnitude
        or np.abs(net_moment).max() > bounds.equilibrium * magnitude * interval.size
    ):
        raise ContactInvariantError(
            f"frame at parameter {state.parameter:.12g} out of equilibrium: net force {net_force.tolist()} N, "
            f"net moment {net_moment.tolist()} N·m",
            "equilibrium",
            {"": ()},
            state.parameter,
        )


def _invariant_error(problem: SolidProblem, invariant: str, nodes: IntArray, bodies: IntArray, parameter: float) -> NoReturn:
    violations: dict[str, tuple[int, ...]] = {}
    for node, k in zip(nodes.tolist(), bodies.tolist()):
        violations.setdefault(problem.bodies[k].name, ())
        violations[problem.bodies[k].name] += (int(node),)
    described = "; ".join(f"{name}: nodes {list(found)}" for name, found in violations.items())
    raise ContactInvariantError(f"frame at parameter {parameter:.12g} breaks '{invariant}' ({described})", invariant, violations, parameter)


def _check_progress(events: list[ContactEvent], new: int, tie: float) -> None:
    """Raise NonConvergenceError when the events from index `new` on repeat, at the parameter of the
    events before them (within `tie`), a transition made there more than TOLERANCES.max_repeats times: a stick
    ↔ slip cycle across intervals of zero length (the rate problem says slide, every step says the
    slip reverses: a slider that softens as it slides, with no quasi-static continuation)."""
    if not events[new:]:
        return
    rho = events[-1].parameter
    at_instant = []
    for event in reversed(events):
        if abs(event.parameter - rho) > tie:
            break
        at_instant.append(event)
    if len(at_instant) <= TOLERANCES.max_repeats:
        return
    counts: dict[tuple[str, int], int] = {}
    for event in at_instant:
        counts[(event.type, event.node)] = counts.get((event.type, event.node), 0) + 1
    (kind, node), repeats = max(counts.items(), key=lambda item: item[1])
    if repeats > TOLERANCES.max_repeats:
        raise NonConvergenceError(
            f"event {kind} at node {node} repeats {repeats} times at parameter {rho:.12g}: stick and slip "
            "alternate without progress (no quasi-static continuation)",
            node=node,
            event=kind,
        )


def _all_watched(problem: SolidProblem, state: SolidState, watch: IntArray) -> bool:
    return not len(np.setdiff1d(np.setdiff1d(problem.candidates, state.nodes), watch))


def _nearest_gaps(problem: SolidProblem, nodes: IntArray, points: FloatArray, centers: FloatArray) -> FloatArray:
    """Smallest gap (s,) of points (s, 3) of `nodes` to any body, metres (inf without bodies)."""
    gaps = np.full(len(nodes), np.inf)
    for k, body in enumerate(problem.bodies):
        gaps = np.minimum(gaps, body.shape.gap(points - centers[k]))
    return gaps


def _candidate_points(interval: _Interval, snap: _Snapshot, contacts: IntArray | None = None) -> tuple[IntArray, FloatArray]:
    """Every free candidate node (s,) — not in `contacts`, default the interval's — and its position
    (s, 3) at the snapshot, by one product with the candidate rows of K⁺ (contiguous when they are
    the reduction's prioritised rows)."""
    problem = interval.problem
    red: ContactReduction = problem.reduction
    candidates = problem.candidates
    rows = (3 * candidates[:, None] + np.arange(3)).ravel()
    motion = (
        red.apply_flexibility(interval.dofs, snap.forces.ravel(), rows)
        + snap.load_factor * interval.deflection[rows]
        + red.rigid_modes[rows] @ snap.modes
    )
    free = ~np.isin(candidates, interval.state.nodes if contacts is None else contacts)
    return candidates[free], (problem.rest[candidates] + motion.reshape(-1, 3))[free]


def _unwatched(interval: _Interval, snap: _Snapshot, watch: IntArray, margin: float) -> tuple[IntArray, IntArray]:
    """Free candidates outside `watch`: those inside a body (missed), and those within `margin` of one."""
    free, points = _candidate_points(interval, snap)
    outside = ~np.isin(free, watch)
    gaps = _nearest_gaps(interval.problem, free[outside], points[outside], interval.centers(snap.rho))
    return free[outside][gaps <= -TOLERANCES.at_limit * interval.size], free[outside][gaps < margin]
