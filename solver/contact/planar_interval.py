"""The planar engine's interval: one fixed contact configuration between two events, and the transitions at an event."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Iterator, Sequence, SupportsIndex

import numpy as np

from solver.arrays import FloatArray, IntArray
from solver.contact.engine import EVENT_ORDER, ContactEvent, EventLabel, EventRoot, NonConvergenceError, _earliest
from solver.contact.planar_state import ContactProblem, ContactState
from solver.contact.tolerances import TOLERANCES
from solver.reduced import ContactBlocks
from solver.tips import TipShape


@dataclass(frozen=True, eq=False)
class _Snapshot:
    """Everything at one ρ inside an interval (fixed contact configuration)."""

    rho: float
    coordinates: FloatArray  # (p,) λ of sliding nodes
    positions: FloatArray  # (m, 2) contact node positions
    forces: FloatArray  # (m, 2)
    coordinate_rates: FloatArray  # (p,) dλ/dρ
    position_rates: FloatArray  # (m, 2)
    force_rates: FloatArray  # (m, 2)


class _Interval:
    """The fixed contact configuration between two events, evaluated at any ρ."""

    def __init__(self, problem: ContactProblem, state: ContactState, velocities: FloatArray) -> None:
        self.problem = problem
        self.state = state
        self.velocities: FloatArray = np.asarray(velocities, dtype=float)
        self.blocks: ContactBlocks = problem.reduction.blocks(state.nodes)
        m = len(state.nodes)
        self.C4 = self.blocks.C.reshape(m, 2, m, 2)
        self.rest = problem.rest[state.nodes]
        self.node_velocity = self.velocities[state.body]
        self.slide = np.flatnonzero(state.sliding)
        self.stick = np.flatnonzero(~state.sliding)
        bodies = problem.bodies
        self.tips: list[TipShape | None] = [bodies[k].shape for k in state.body]
        self.mu = np.array([bodies[k].mu for k in state.body])
        self.bonded = np.array([bodies[k].bonded for k in state.body], dtype=bool)
        # Per body with a tip: its contact rows, and the positions of its sliding rows in `slide`.
        self.groups: list[tuple[TipShape, int, IntArray, IntArray]] = []
        for k, body in enumerate(bodies):
            rows = np.flatnonzero(state.body == k)
            if body.shape is None or len(rows) == 0:
                continue
            sliding_positions = np.flatnonzero(state.body[self.slide] == k)
            self.groups.append((body.shape, k, rows, sliding_positions))
        self.stick_coordinates = np.zeros(m)
        for tip, _, rows, _ in self.groups:
            self.stick_coordinates[rows] = tip.coordinate(state.relative[rows])
        self.start_coordinates = self.stick_coordinates[self.slide]
        self.slide_sign = state.slip_sign[self.slide]
        self.slide_mu = self.mu[self.slide]
        self.C_slide = self.C4[self.slide][:, :, self.slide, :]
        dofs = problem.reduction.contact_dofs(state.nodes)
        free = np.setdiff1d(problem.boundary, state.nodes)
        self.free_boundary = free
        boundary_dofs = (2 * free[:, None] + np.arange(2)).ravel()
        self.boundary_flexibility = problem.reduction.flexibility_block(boundary_dofs, dofs)
        self.boundary_modes = problem.reduction.rigid_modes[boundary_dofs]
        self.force_scale = 1.0
        self.length = 1.0
        self.size = float(np.ptp(problem.rest, axis=0).max())

    # -- kinematics
    def centers(self, rho: float) -> FloatArray:
        return self.state.centers + self.velocities * (rho - self.state.parameter)

    def positions(self, rho: float, coordinates: FloatArray) -> FloatArray:
        centers = self.centers(rho)
        positions = centers[self.state.body] + self.state.relative
        for tip, k, _, sliding_positions in self.groups:
            if len(sliding_positions):
                positions[self.slide[sliding_positions]] = centers[k] + tip.point(coordinates[sliding_positions])
        return positions

    def forces(self, positions: FloatArray) -> FloatArray:
        forces: FloatArray = (self.blocks.C @ (positions - self.rest).ravel()).reshape(-1, 2)
        return forces

    def normals_tangents(self, coordinates: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(m, 2) outward tip normals and tangents at every contact node (zeros for bonded nodes)."""
        lam = self.stick_coordinates.copy()
        lam[self.slide] = coordinates
        normals = np.zeros((len(lam), 2))
        tangents = np.zeros((len(lam), 2))
        for tip, _, rows, _ in self.groups:
            normals[rows] = tip.normal(lam[rows])
            tangents[rows] = tip.tangent(lam[rows])
        return normals, tangents

    def _sliding_geometry(self, coordinates: FloatArray) -> list[FloatArray]:
        """Per sliding node (p, 2): normal, tangent, dpoint/dλ, dnormal/dλ, dtangent/dλ."""
        p = len(self.slide)
        arrays = [np.zeros((p, 2)) for _ in range(5)]
        for tip, _, _, sliding_positions in self.groups:
            if len(sliding_positions):
                lam = coordinates[sliding_positions]
                for array, function in zip(
                    arrays, (tip.normal, tip.tangent, tip.point_derivative, tip.normal_derivative, tip.tangent_derivative)
                ):
                    array[sliding_positions] = function(lam)
        return arrays

    # -- sliding nodes
    def _slide_residual_jacobian(
        self, forces: FloatArray, coordinates: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Slip equations R_k = f_k·(t̂ + sμn̂) (p,), their Jacobian in λ (p, p), weights and dpoint/dλ."""
        normal, tangent, dpoint, dnormal, dtangent = self._sliding_geometry(coordinates)
        s_mu = (self.slide_sign * self.slide_mu)[:, None]
        weights = tangent + s_mu * normal
        sliding_forces = forces[self.slide]
        residual = np.einsum("ki,ki->k", sliding_forces, weights)
        jacobian = np.einsum("ki,kilj,lj->kl", weights, self.C_slide, dpoint)
        jacobian[np.diag_indices_from(jacobian)] += np.einsum("ki,ki->k", sliding_forces, dtangent + s_mu * dnormal)
        return residual, jacobian, weights, dpoint

    def solve_sliding(self, rho: float, guess: FloatArray) -> FloatArray:
        """λ of the sliding nodes at ρ: Newton on f·(t̂ + sμn̂) = 0 from `guess`."""
        coordinates: FloatArray = np.array(guess, dtype=float)
        if len(self.slide) == 0:
            return coordinates
        scale = max(self.force_scale, TOLERANCES.scale_floor)
        for _ in range(60):
            forces = self.forces(self.positions(rho, coordinates))
            residual, jacobian, _, _ = self._slide_residual_jacobian(forces, coordinates)
            if np.max(np.abs(residual)) <= TOLERANCES.planar_slip_residual * scale:
                return coordinates
            try:
                step = np.linalg.solve(jacobian, -residual)
            except np.linalg.LinAlgError:
                break
            shrink = 1.0
            while shrink > 1e-4:
                trial = coordinates + shrink * step
                trial_residual = self._slide_residual_jacobian(self.forces(self.positions(rho, trial)), trial)[0]
                if np.max(np.abs(trial_residual)) < np.max(np.abs(residual)) or shrink <= 1e-3:
                    break
                shrink *= 0.5
            coordinates = trial
            if np.max(np.abs(shrink * step)) < 1e-15:
                forces = self.forces(self.positions(rho, coordinates))
                residual = self._slide_residual_jacobian(forces, coordinates)[0]
                if np.max(np.abs(residual)) <= TOLERANCES.planar_slip_accept * scale:
                    return coordinates
                break
        worst = int(self.state.nodes[self.slide[int(np.argmax(np.abs(residual)))]])
        raise NonConvergenceError(f"slip equations did not converge at parameter {rho:.12g} (node {worst})", node=worst, event="slide")

    def snapshot(self, rho: float, guess: FloatArray) -> _Snapshot:
        """The configuration at ρ, the sliding nodes' λ solved by Newton from `guess`."""
        return self.evaluate(rho, self.solve_sliding(rho, guess))

    def evaluate(self, rho: float, coordinates: FloatArray) -> _Snapshot:
        """The configuration at ρ with the sliding nodes at `coordinates` (not solved), and its rates.

        The rates follow from differentiating the slip equations R(λ, ρ) = 0 in ρ:
        ∂R/∂λ · dλ/dρ = −∂R/∂ρ, with ∂R/∂ρ = (C v̄)_k·(t̂ + sμn̂) (v̄ the contacts' rigid velocities).
        """
        coordinates = np.asarray(coordinates, dtype=float)
        positions = self.positions(rho, coordinates)
        forces = self.forces(positions)
        position_rates = self.node_velocity.copy()
        coordinate_rates = np.zeros(len(self.slide))
        if len(self.slide):
            _, jacobian, weights, derivatives = self._slide_residual_jacobian(forces, coordinates)
            base_force_rates = (self.blocks.C @ position_rates.ravel()).reshape(-1, 2)
            residual_rates = np.einsum("kj,kj->k", base_force_rates[self.slide], weights)
            try:
                coordinate_rates = np.linalg.solve(jacobian, -residual_rates)
            except np.linalg.LinAlgError:
                # A fold of the sliding path (the slip equations' Jacobian is singular): the planar engine
                # has no continuation through it (the solid engine steps through folds).
                node = int(self.state.nodes[self.slide[0]]) if len(self.slide) == 1 else None
                raise NonConvergenceError(
                    f"the sliders' rate system is singular at parameter {rho:.12g} (a fold of the sliding path: "
                    f"sliding nodes {[int(n) for n in self.state.nodes[self.slide]]})",
                    node=node,
                    event="slide",
                ) from None
            position_rates[self.slide] += derivatives * coordinate_rates[:, None]
        force_rates = (self.blocks.C @ position_rates.ravel()).reshape(-1, 2)
        return _Snapshot(rho, coordinates, positions, forces, coordinate_rates, position_rates, force_rates)

    def boundary_displacements(self, contact_displacements: FloatArray) -> FloatArray:
        """Displacements (b, 2) of the free boundary nodes for contact displacements (m, 2): linear."""
        delta = np.asarray(contact_displacements).ravel()
        forces = self.blocks.C @ delta
        beta = self.blocks.E.T @ delta
        displacements: FloatArray = (self.boundary_flexibility @ forces + self.boundary_modes @ beta).reshape(-1, 2)
        return displacements

    def free_points(self, snap: _Snapshot) -> tuple[FloatArray, FloatArray]:
        """Positions (b, 2) of the free boundary nodes at the snapshot and their rates per unit ρ."""
        points = self.problem.rest[self.free_boundary] + self.boundary_displacements(snap.positions - self.rest)
        return points, self.boundary_displacements(snap.position_rates)

    def free_relative(self, snap: _Snapshot) -> Iterator[tuple[int, TipShape, FloatArray, FloatArray]]:
        """For each body with a tip (k, its shape): the free boundary nodes' positions (b, 2) relative to its
        centre and their rates relative to its motion, per unit ρ (nothing without free boundary nodes)."""
        if not len(self.free_boundary):
            return
        points, rates = self.free_points(snap)
        centers = self.centers(snap.rho)
        for k, body in enumerate(self.problem.bodies):
            if body.shape is not None:  # not bonded
                yield k, body.shape, points - centers[k], rates - self.velocities[k]

    # -- event functions, dimensionless, positive while the configuration is valid
    def event_values(self, snap: _Snapshot) -> tuple[FloatArray, list[EventLabel]]:
        """B: f_n; C: μf_n − |f_t| (per force scale); D: s·slip rate (per size/length); A: gap (per size).

        Labels are (type, node id, body index).
        """
        normals, tangents = self.normals_tangents(snap.coordinates)
        f_n = np.einsum("ij,ij->i", snap.forces, normals) / self.force_scale
        f_t = np.einsum("ij,ij->i", snap.forces, tangents) / self.force_scale
        values: list[float] = []
        labels: list[EventLabel] = []
        nodes, bodies = self.state.nodes, self.state.body
        for t in range(len(nodes)):
            if self.bonded[t]:
                continue
            values.append(f_n[t])
            labels.append(("B", int(nodes[t]), int(bodies[t])))
            if not self.state.sliding[t] and np.isfinite(self.mu[t]):
                values.append(self.mu[t] * f_n[t] - abs(f_t[t]))
                labels.append(("C", int(nodes[t]), int(bodies[t])))
        for k, row in enumerate(self.slide):
            if self.mu[row] > 0:
                tip = self.tips[row]
                assert tip is not None  # a sliding node's body is not bonded
                speed = np.linalg.norm(tip.point_derivative(snap.coordinates[k]))
                values.append(self.state.slip_sign[row] * snap.coordinate_rates[k] * speed * self.length / self.size)
                labels.append(("D", int(nodes[row]), int(bodies[row])))
        for k, shape, relative, _ in self.free_relative(snap):
            values.extend((shape.gap(relative) / self.size).tolist())
            labels.extend(("A", int(q), k) for q in self.free_boundary)
        return np.array(values), labels

    def affine_roots(self, snap: _Snapshot, horizon: float) -> list[EventRoot]:
        """Exact next roots (ρ, type, node, body) when every contact node sticks.

        Contact forces and free-node positions are affine in ρ: B and C have linear roots and A
        the tip's closed-form entry root (a quadratic for a circular tip).
        """
        normals, tangents = self.normals_tangents(snap.coordinates)
        roots: list[EventRoot] = []
        nodes, bodies = self.state.nodes, self.state.body
        for t in range(len(nodes)):
            if self.bonded[t]:
                continue
            f_n, df_n = snap.forces[t] @ normals[t], snap.force_rates[t] @ normals[t]
            if df_n < 0 and f_n > 0:
                roots.append((-f_n / df_n, "B", int(nodes[t]), int(bodies[t])))
            if np.isfinite(self.mu[t]):
                f_t, df_t = snap.forces[t] @ tangents[t], snap.force_rates[t] @ tangents[t]
                for sign in (1.0, -1.0):
                    g, dg = self.mu[t] * f_n - sign * f_t, self.mu[t] * df_n - sign * df_t
                    if dg < 0 and g > 0:
                        roots.append((-g / dg, "C", int(nodes[t]), int(bodies[t])))
        for k, shape, relative, relative_rate in self.free_relative(snap):
            entry = shape.entry_parameter(relative, relative_rate)
            for q in np.flatnonzero(entry <= horizon):
                roots.append((float(entry[q]), "A", int(self.free_boundary[q]), k))
        return [(snap.rho + s, kind, node, body) for s, kind, node, body in roots if s <= horizon]


@dataclass(frozen=True, eq=False)
class FrameRates:
    """What the motion at a frame adds to its check: signed slip speeds of the contact nodes,
    s·|∂x/∂λ|·dλ/dρ (m per unit ρ, 0 when sticking), the fastest body's speed V (m per unit ρ) and
    the interval's force scale (N, see `InvariantTolerances`)."""

    speeds: FloatArray
    reference: float
    force_scale: float = 0.0


def _slip_rates(interval: _Interval, snap: _Snapshot) -> FrameRates:
    speeds = np.zeros(len(interval.state.nodes))
    for k, t in enumerate(interval.slide):
        if interval.mu[t] > 0:  # a frictionless node may slide either way
            tip = interval.tips[t]
            assert tip is not None  # a sliding node's body is not bonded
            speed = np.linalg.norm(tip.point_derivative(snap.coordinates[k]))
            speeds[t] = interval.state.slip_sign[t] * snap.coordinate_rates[k] * speed
    return _frame_rates(interval, speeds)


def _frame_rates(interval: _Interval, speeds: FloatArray) -> FrameRates:
    """The frame check's rates: `speeds` (m,) with the interval's fastest body speed and force scale."""
    reference = float(np.linalg.norm(interval.velocities, axis=1).max()) if len(interval.velocities) else 0.0
    return FrameRates(speeds, reference, interval.force_scale)


def _make_interval(problem: ContactProblem, state: ContactState, velocities: FloatArray, length: float) -> _Interval:
    interval = _Interval(problem, state, velocities)
    rates_scale = np.abs(interval.blocks.C).max() * max(np.abs(velocities).max(), TOLERANCES.scale_floor) * length
    interval.force_scale = max(np.abs(state.forces).max() if len(state.forces) else 0.0, rates_scale, TOLERANCES.scale_floor)
    interval.length = length
    return interval


def _next_event(
    interval: _Interval, end: float, step: float, tie: float, tolerance: float
) -> tuple[list[EventLabel] | None, _Snapshot, FloatArray]:
    """Locate the first event in (ρ_l, end]; return (events or None, snapshot there, work per body)."""
    rho0 = interval.state.parameter
    start = interval.snapshot(rho0, interval.start_coordinates)
    bodies = len(interval.problem.bodies)
    if len(interval.slide) == 0:
        roots = [r for r in interval.affine_roots(start, end - rho0) if r[0] > rho0 + tolerance]
        hit, rho_hit = _earliest(roots, tie)
        rho_stop = rho_hit if hit and rho_hit is not None else end
        final = interval.snapshot(rho_stop, start.coordinates)
        return hit, final, _trapezoid_work(interval, start, final, bodies)
    from scipy.optimize import brentq  # scipy.optimize: 0.15-0.4 s of imports, paid only by a run whose contacts slide

    values0, labels = interval.event_values(start)
    armed = values0 > TOLERANCES.arm_level
    work = np.zeros(bodies)
    previous = start
    rho = rho0
    while rho < end - tolerance:
        rho_next = min(rho + step, end)
        guess = previous.coordinates + previous.coordinate_rates * (rho_next - rho)
        current = interval.snapshot(rho_next, guess)
        values, _ = interval.event_values(current)
        crossed = np.flatnonzero(armed & (values <= 0))
        if len(crossed):
            roots = []
            for index in crossed:
                function = _event_function(interval, previous, index)
                root = brentq(function, previous.rho, current.rho, xtol=tolerance, rtol=4 * np.finfo(float).eps)
                kind, node, body = labels[index]
                roots.append((root, kind, node, body))
            hit, rho_hit = _earliest(roots, tie)
            assert rho_hit is not None  # `crossed` gave roots
            guess = previous.coordinates + previous.coordinate_rates * (rho_hit - previous.rho)
            final = interval.snapshot(rho_hit, guess)
            work += _simpson_work(interval, previous, final, bodies)
            return hit, final, work
        work += _simpson_work(interval, previous, current, bodies)
        armed |= values > TOLERANCES.arm_level
        previous, rho = current, rho_next
    return None, previous, work


def _event_function(interval: _Interval, left: _Snapshot, index: SupportsIndex) -> Callable[[float], float]:
    def value(rho: float) -> float:
        guess = left.coordinates + left.coordinate_rates * (rho - left.rho)
        return float(interval.event_values(interval.snapshot(rho, guess))[0][index])

    return value


def _trapezoid_work(interval: _Interval, a: _Snapshot, b: _Snapshot, bodies: int) -> FloatArray:
    """Σ_t ∫ f_t·dδ_t per body; exact for an affine interval (eq. 4.12)."""
    per_node = 0.5 * np.einsum("ij,ij->i", a.forces + b.forces, b.positions - a.positions)
    # numpy's stubs type bincount as intp, also with weights (it is float64 then).
    return np.bincount(interval.state.body, weights=per_node, minlength=bodies)  # type: ignore[return-value]


def _simpson_work(interval: _Interval, a: _Snapshot, b: _Snapshot, bodies: int) -> FloatArray:
    mid_rho = 0.5 * (a.rho + b.rho)
    mid = interval.snapshot(mid_rho, a.coordinates + a.coordinate_rates * (mid_rho - a.rho))
    power = [np.einsum("ij,ij->i", s.forces, s.position_rates) for s in (a, mid, b)]
    per_node = (b.rho - a.rho) / 6.0 * (power[0] + 4.0 * power[1] + power[2])
    # numpy's stubs type bincount as intp, also with weights (it is float64 then).
    return np.bincount(interval.state.body, weights=per_node, minlength=bodies)  # type: ignore[return-value]


def _state_at(interval: _Interval, snap: _Snapshot) -> ContactState:
    state = interval.state
    relative = snap.positions - interval.centers(snap.rho)[state.body]
    red = interval.problem.reduction
    field, _ = red.deformation(interval.blocks, (snap.positions - interval.rest).ravel())
    return replace(
        state,
        parameter=snap.rho,
        centers=interval.centers(snap.rho),
        relative=relative,
        forces=snap.forces,
        displacements=field,
    )


def _apply(problem: ContactProblem, interval: _Interval, state: ContactState, snap: _Snapshot, hit: Sequence[EventLabel]) -> ContactState:
    """Make the transitions of simultaneous events; the field is continuous across them."""
    nodes, body = list(state.nodes), list(state.body)
    sliding, sign, relative = list(state.sliding), list(state.slip_sign), list(state.relative)
    forces = list(state.forces)
    normals, tangents = interval.normals_tangents(snap.coordinates)
    remove: set[int] = set()
    for kind, node, _ in hit:
        if kind == "A":
            continue
        t = nodes.index(node)
        if kind == "B":
            remove.add(t)
        elif kind == "C":
            # The node slips against its tangential force; a new contact has none yet, so its rate decides.
            f_t = snap.forces[t] @ tangents[t]
            pull = f_t if abs(f_t) > TOLERANCES.direction * interval.force_scale else snap.force_rates[t] @ tangents[t]
            sliding[t] = True
            sign[t] = -1.0 if pull >= 0 else 1.0
        elif kind == "D":
            sliding[t] = False
            sign[t] = 0.0
    for kind, node, k in hit:
        if kind == "A":
            tip = problem.bodies[k].shape
            assert tip is not None  # A: a node reaches a tip, never a bonded support
            point = problem.rest[node] + state.displacements[node]
            nodes.append(node)
            body.append(k)
            sliding.append(False)
            sign.append(0.0)
            relative.append(tip.project(point - state.centers[k]))
            forces.append(np.zeros(2))
    keep = [t for t in range(len(nodes)) if t not in remove]
    return _recompute(
        problem,
        interval.force_scale,
        replace(
            state,
            nodes=np.array([nodes[t] for t in keep], dtype=np.int64),
            body=np.array([body[t] for t in keep], dtype=np.int64),
            sliding=np.array([sliding[t] for t in keep], dtype=bool),
            slip_sign=np.array([sign[t] for t in keep], dtype=float),
            relative=np.array([relative[t] for t in keep]).reshape(-1, 2),
            forces=np.array([forces[t] for t in keep]).reshape(-1, 2),
        ),
    )


def _recompute(problem: ContactProblem, force_scale: float, state: ContactState) -> ContactState:
    """Forces and field of a state whose contact configuration just changed (same ρ, same positions).

    force_scale (N) sets the slip equations' tolerance: forces below `EngineTolerances.planar_slip_residual` of it are round-off.
    """
    if len(state.nodes) < 2:
        return state
    interval = _Interval(problem, state, np.zeros_like(state.centers))
    interval.force_scale = force_scale
    snap = interval.snapshot(state.parameter, interval.start_coordinates)
    return _state_at(interval, snap)


def _settle(
    problem: ContactProblem,
    state: ContactState,
    velocity_of: Callable[[ContactState], FloatArray],
    length: float,
    max_rounds: int | None = None,
) -> tuple[ContactState, list[ContactEvent], FrameRates | None]:
    """Cascade the zero-length transitions a new configuration needs at once.

    Returns (state, events, slip rates of the settled state). A state left with fewer than two contacts has
    no interval (and no slip rates): its frame is checked against the force scale of the configuration its
    events came from (FrameRates without speeds; None if there was none), not against its own round-off forces.
    """
    events: list[ContactEvent] = []
    rounds = max_rounds or 4 * (len(state.nodes) + 5)
    seen: dict[tuple[str, int], int] = {}
    previous: _Interval | None = None
    for _ in range(rounds):
        if len(state.nodes) < 2:
            if previous is None:
                return state, events, None
            return state, events, _frame_rates(previous, np.zeros(len(state.nodes)))
        interval = previous = _make_interval(problem, state, velocity_of(state), length)
        snap = interval.snapshot(state.parameter, interval.start_coordinates)
        hit = _immediate(interval, snap)
        if not hit:
            return state, events, _slip_rates(interval, snap)
        for kind, node, body in hit:
            key = (kind, node)
            seen[key] = seen.get(key, 0) + 1
            if seen[key] > 2:
                raise NonConvergenceError(
                    f"event {kind} at node {node} repeats without progress at parameter {state.parameter:.12g}",
                    node=node,
                    event=kind,
                )
            events.append(ContactEvent(kind, problem.bodies[body].name, node, state.parameter))
        state = _apply(problem, interval, state, snap, hit)
    raise NonConvergenceError(f"zero-length events do not settle at parameter {state.parameter:.12g}")


def _immediate(interval: _Interval, snap: _Snapshot) -> list[EventLabel]:
    """Transitions inconsistent from the start: value at its limit and moving the wrong way."""
    normals, tangents = interval.normals_tangents(snap.coordinates)
    scale = interval.force_scale
    hit: list[EventLabel] = []
    for t in range(len(interval.state.nodes)):
        if interval.bonded[t]:
            continue
        node, body = int(interval.state.nodes[t]), int(interval.state.body[t])
        f_n, df_n = snap.forces[t] @ normals[t], snap.force_rates[t] @ normals[t]
        if f_n <= TOLERANCES.at_limit * scale and df_n < 0:
            hit.append(("B", node, body))
            continue
        if not interval.state.sliding[t] and np.isfinite(interval.mu[t]):
            f_t, df_t = snap.forces[t] @ tangents[t], snap.force_rates[t] @ tangents[t]
            g = interval.mu[t] * f_n - abs(f_t)
            dg = interval.mu[t] * df_n - (np.sign(f_t) * df_t if abs(f_t) > TOLERANCES.direction * scale else abs(df_t))
            if g <= TOLERANCES.at_limit * scale and dg < 0:
                hit.append(("C", node, body))
    for k, row in enumerate(interval.slide):
        if interval.mu[row] > 0 and interval.state.slip_sign[row] * snap.coordinate_rates[k] < 0:
            hit.append(("D", int(interval.state.nodes[row]), int(interval.state.body[row])))
    for k, shape, relative, relative_rate in interval.free_relative(snap):
        gap, gap_rate = shape.gap(relative), shape.gap_rate(relative, relative_rate)
        touching = np.flatnonzero((gap <= TOLERANCES.at_limit * interval.size) & (gap_rate < 0))
        hit.extend(("A", int(interval.free_boundary[q]), k) for q in touching)
    return sorted(hit, key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]))
