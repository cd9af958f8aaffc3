"""The planar engine's per-frame invariants (compression, Coulomb cones, slip sense, no penetration, equilibrium)."""

from __future__ import annotations


import numpy as np

from solver.arrays import FloatArray, IntArray
from solver.contact.engine import ContactInvariantError
from solver.contact.tolerances import PLANAR_INVARIANTS, InvariantTolerances
from solver.contact.planar_interval import FrameRates, _Interval, _slip_rates
from solver.contact.planar_state import ContactProblem, ContactState
from solver.tips import TipShape


def _node_list(nodes: IntArray) -> str:
    return ", ".join(str(int(node)) for node in nodes)


def object_size(problem: ContactProblem) -> float:
    """L (m): the largest extent of the object's rest nodes, the length scale of the invariants."""
    return float(np.ptp(problem.rest, axis=0).max())


def nodes_inside_tip(
    problem: ContactProblem,
    positions: FloatArray,
    center: FloatArray,
    tip: TipShape,
    contacts: IntArray,
    tolerances: InvariantTolerances = PLANAR_INVARIANTS,
) -> tuple[IntArray, FloatArray]:
    """Boundary nodes other than `contacts` that lie inside `tip` centred at `center`, and their depths (m).

    positions: (n, 2) current node positions, m. Inside means a gap below −tolerances.penetration·L.
    """
    candidates = np.setdiff1d(problem.boundary, contacts)
    gap = tip.gap(positions[candidates] - center)
    inside = gap < -tolerances.penetration * object_size(problem)
    return candidates[inside], -gap[inside]


def slip_rates(problem: ContactProblem, state: ContactState, velocities: FloatArray) -> FrameRates:
    """The slip rates of `state`'s sliding nodes when the bodies move with `velocities` (f, 2), at
    the state's own surface coordinates (the slip equations are not re-solved)."""
    if len(state.nodes) < 2 or not state.sliding.any():
        return FrameRates(np.zeros(len(state.nodes)), float(np.linalg.norm(velocities, axis=1).max()))
    interval = _Interval(problem, state, velocities)
    interval.force_scale = 0.0  # the frame's own forces set the scale
    return _slip_rates(interval, interval.evaluate(state.parameter, interval.start_coordinates))


def check_invariants(
    problem: ContactProblem,
    state: ContactState,
    velocities: FloatArray | None = None,
    tolerances: InvariantTolerances = PLANAR_INVARIANTS,
) -> None:
    """Raise `ContactInvariantError` unless `state` is a mechanically valid frame.

    Checked, in this order (the first one broken is reported, with every body and node breaking
    it): compressive normal forces (bonded supports exempt), sticking forces inside the Coulomb cone
    |f_t| ≤ μ f_n, sliding forces on it opposing the recorded slip sense, f_t = −s μ f_n (thesis
    §4.3: friction opposes the slip), with `velocities` (f, 2) the slip going the recorded way
    (s·dλ/dρ ≥ 0), no boundary node inside a tip it is not in contact with, and equilibrium of the
    contact forces on the free body, Σ f = 0 and Σ (x − x̄) × f = 0 (the rigid modes of (3.7) are
    orthogonal to the contact forces). Tolerances: `InvariantTolerances`.
    """
    rates = None if velocities is None else slip_rates(problem, state, np.asarray(velocities, dtype=float))
    _check_frame(problem, state, rates, tolerances)


def _check_frame(
    problem: ContactProblem, state: ContactState, rates: FrameRates | None, tolerances: InvariantTolerances = PLANAR_INVARIANTS
) -> None:
    forces = state.forces
    scale = float(np.linalg.norm(forces, axis=1).max()) if len(forces) else 0.0
    if rates is not None:
        scale = max(scale, rates.force_scale)
    names = [body.name for body in problem.bodies]
    checks: dict[str, list[tuple[int, int, float]]] = {"tension": [], "cone": [], "off_cone": [], "slip_direction": [], "penetration": []}
    for t, node in enumerate(state.nodes.tolist()):
        k = int(state.body[t])
        body = problem.bodies[k]
        if body.shape is None:  # bonded
            continue
        coordinate = body.shape.coordinate(state.relative[t])
        f_n = float(forces[t] @ body.shape.normal(coordinate))
        f_t = float(forces[t] @ body.shape.tangent(coordinate))
        if f_n < -tolerances.force * scale:
            checks["tension"].append((k, node, f_n))
        if not np.isfinite(body.mu):
            continue
        if state.sliding[t]:
            miss = f_t + state.slip_sign[t] * body.mu * f_n
            if abs(miss) > tolerances.cone * scale:
                checks["off_cone"].append((k, node, miss))
            if rates is not None and rates.speeds[t] < -tolerances.slip * rates.reference:
                checks["slip_direction"].append((k, node, rates.speeds[t]))
        elif abs(f_t) > body.mu * f_n + tolerances.force * scale:
            checks["cone"].append((k, node, abs(f_t) - body.mu * f_n))
    positions = problem.rest + state.displacements
    for k, body in enumerate(problem.bodies):
        if body.shape is not None:  # not bonded
            inside, depths = nodes_inside_tip(problem, positions, state.centers[k], body.shape, state.nodes[state.body == k], tolerances)
            checks["penetration"].extend((k, int(q), -depth) for q, depth in zip(inside, depths))
    describe = {
        "tension": ("normal force is tensile", "N"),
        "cone": ("sticking force is outside its friction cone by", "N"),
        "off_cone": ("sliding force is off its friction cone (or not opposing its slip) by", "N"),
        "slip_direction": ("node slides against the sense its friction opposes, at", "m per unit parameter"),
        "penetration": ("boundary node is inside the tip by", "m"),
    }
    for invariant, found in checks.items():
        if not found:
            continue
        violations: dict[str, tuple[int, ...]] = {}
        worst: dict[str, float] = {}
        for k, node, value in found:
            violations.setdefault(names[k], ())
            violations[names[k]] += (node,)
            worst[names[k]] = min(worst.get(names[k], np.inf), value)
        text, unit = describe[invariant]
        per_finger = "; ".join(
            f"{name}: nodes {_node_list(np.array(nodes))} (worst {abs(worst[name]):.3g} {unit})" for name, nodes in violations.items()
        )
        raise ContactInvariantError(
            f"invariant broken at parameter {state.parameter:.12g}: {text} — {per_finger} (force scale {scale:.3g} N)",
            invariant,
            violations,
            state.parameter,
        )
    if len(forces) == 0:
        return
    rest = problem.rest[state.nodes]
    arm = rest - rest.mean(axis=0)
    net = forces.sum(axis=0)
    moment = float(np.sum(arm[:, 0] * forces[:, 1] - arm[:, 1] * forces[:, 0]))
    size = object_size(problem)
    if np.linalg.norm(net) > tolerances.equilibrium * scale or abs(moment) > tolerances.equilibrium * scale * size:
        raise ContactInvariantError(
            f"invariant broken at parameter {state.parameter:.12g}: the contact forces are not in equilibrium — "
            f"net force ({net[0]:.3g}, {net[1]:.3g}) N, moment {moment:.3g} N·m (force scale {scale:.3g} N)",
            "equilibrium",
            {"": ()},
            state.parameter,
        )
