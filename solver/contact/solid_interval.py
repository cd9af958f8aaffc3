"""The solid engine's interval: one fixed contact configuration between two events, evaluated at any ρ."""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import cast

import numpy as np
import numpy.typing as npt

from solver.arrays import BoolArray, FloatArray, IntArray
from solver.contact.configuration import _Configuration, _configuration
from solver.contact.engine import EventLabel, EventRoot, EventType, NonConvergenceError
from solver.contact.fields import DeferredField
from solver.contact.slip import SlipGeometry, SlipJacobian, _cone_exit, _slip_layout, _solve_slip_system, slip_system
from solver.contact.solid_state import SolidProblem, SolidState
from solver.contact.tolerances import TOLERANCES
from solver.tips3d import ContactShape

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class _Snapshot:
    """Everything at one ρ inside an interval (fixed contact configuration)."""

    rho: float
    load_factor: float
    coordinates: FloatArray  # (m, 2) slip coordinates ξ from the interval's start (zero for sticking nodes), m
    positions: FloatArray  # (m, 3)
    forces: FloatArray  # (m, 3)
    normals: FloatArray  # (m, 3)
    coordinate_rates: FloatArray  # (m, 2) dξ/dρ
    slip_rates: FloatArray  # (m,) dγ/dρ of frictional sliders: slip speed over the solid's size (zero otherwise)
    directions: FloatArray  # (m, 3) unit slip directions ŝ of frictional sliders (zero otherwise)
    position_rates: FloatArray  # (m, 3)
    force_rates: FloatArray  # (m, 3)
    normal_rates: FloatArray  # (m, 3) dn̂/dρ (non-zero for nodes sliding on a tip)
    modes: FloatArray  # (r,) rigid-mode coefficients b of the field, Eᵀδ̄ + λ b_L
    slips: FloatArray  # (m,) γ of the frictional sliders' step from the snapshot's base (zero otherwise)


class _Interval:
    """The fixed contact configuration between two events, evaluated at any ρ."""

    def __init__(
        self,
        problem: SolidProblem,
        state: SolidState,
        velocities: FloatArray,
        load_rate: float,
        configuration: _Configuration | None = None,
    ) -> None:
        self.problem = problem
        self.state = state
        self.velocities: FloatArray = np.asarray(velocities, dtype=float)
        self.load_rate = float(load_rate)
        config = configuration if configuration is not None else _configuration(problem, state.nodes)
        self.config = config
        self.blocks = config.blocks
        self.dofs = config.dofs
        self.load_forces = config.load_forces
        self.load_modes = config.load_modes
        self.deflection = config.deflection
        self.free = config.free
        m = len(state.nodes)
        self.m = m
        self.rest = problem.rest[state.nodes]
        self.node_velocity = self.velocities[state.body]
        bodies = problem.bodies
        self.mu = np.array([bodies[k].mu for k in state.body])
        self.slide = np.flatnonzero(state.slip_dofs > 0)
        self.frictional = np.flatnonzero(state.slip_dofs == 1)
        self.frictionless = np.flatnonzero(state.slip_dofs == 2)
        self.stick = np.flatnonzero(state.slip_dofs == 0)
        # Positions of the frictional sliders within `slide` (their rows of the slip system).
        self.frictional_rows = np.flatnonzero(state.slip_dofs[self.slide] == 1)
        self.frictionless_rows = np.flatnonzero(state.slip_dofs[self.slide] == 2)
        self.layout = _slip_layout(len(self.slide), self.frictional_rows, self.frictionless_rows)
        self.groups: list[tuple[int, ContactShape, IntArray]] = []  # (body index, shape, sliding rows of that body)
        for k, body in enumerate(bodies):
            rows = self.slide[state.body[self.slide] == k]
            if len(rows):
                self.groups.append((k, body.shape, rows))
        self.stick_normals = np.zeros((m, 3))
        for k, body in enumerate(bodies):
            rows = np.flatnonzero(state.body == k)
            if len(rows):
                self.stick_normals[rows] = body.shape.normal(state.relative[rows])
        C = self.blocks.C
        p = len(self.slide)
        # C's (slider, slider) blocks as one matrix per column slider s: (p, 3p, 3), rows (t, i), columns k.
        self.slide_stiffness = np.ascontiguousarray(
            C.reshape(m, 3, m, 3)[self.slide][:, :, self.slide, :].transpose(2, 0, 1, 3).reshape(p, 3 * p, 3)
        )
        stick_force_rates = C @ self.node_velocity.ravel()
        self.base_force_rates = (stick_force_rates + self.load_rate * self.load_forces).reshape(-1, 3)
        # The forces with every node where it would be sticking are affine in ρ; only the sliders'
        # offsets from there multiply C (its slider columns), at each evaluation of the slip system.
        self._stick_forces = C @ (state.centers[state.body] + state.relative - self.rest).ravel(), stick_force_rates
        self._slide_columns = np.ascontiguousarray(C[:, (3 * self.slide[:, None] + np.arange(3)).ravel()])
        self.force_scale = 1.0
        self.length = 1.0
        self._label_kinds: npt.NDArray[np.str_] | None = None
        # Row-major (node, [B, C]) entries of event_values: C only for sticking nodes.
        self._contact_mask = np.column_stack([np.ones(m, bool), state.slip_dofs == 0])
        self.size = float(np.ptp(problem.rest, axis=0).max())

    # -- kinematics
    def centers(self, rho: float) -> FloatArray:
        return self.state.centers + self.velocities * (rho - self.state.parameter)

    def load_factor(self, rho: float) -> float:
        return self.state.load_factor + self.load_rate * (rho - self.state.parameter)

    def geometry(self, rho: float, coordinates: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Positions (m, 3), normals (m, 3), dposition/dξ (m, 2, 3), dnormal/dξ (m, 2, 3)."""
        centers = self.centers(rho)
        relative = self.state.relative.copy()
        normals = self.stick_normals.copy()
        derivatives = np.zeros((self.m, 2, 3))
        normal_derivatives = np.zeros((self.m, 2, 3))
        for _, shape, rows in self.groups:
            position, derivative, normal_derivative = shape.slide(self.state.relative[rows], self.state.slip_basis[rows], coordinates[rows])
            relative[rows] = position
            normals[rows] = shape.normal(position)
            derivatives[rows] = derivative
            normal_derivatives[rows] = normal_derivative
        return centers[self.state.body] + relative, normals, derivatives, normal_derivatives

    def forces(self, positions: FloatArray, rho: float) -> FloatArray:
        """(m, 3) contact forces, N, with the contact nodes at `positions` (m, 3) at ρ (5.6): C(q − q̄) + λ f_L."""
        start, rate = self._stick_forces
        forces = start + (rho - self.state.parameter) * rate + self.load_factor(rho) * self.load_forces
        if len(self.slide):
            offsets = positions[self.slide] - self.centers(rho)[self.state.body[self.slide]] - self.state.relative[self.slide]
            forces = forces + self._slide_columns @ offsets.ravel()
        shaped: FloatArray = forces.reshape(-1, 3)
        return shaped

    # -- sliding nodes
    def _unknowns(self, coordinates: FloatArray, slips: FloatArray, directions: FloatArray) -> FloatArray:
        return np.concatenate([coordinates[self.slide].ravel(), slips[self.frictional], directions[self.frictional].ravel()])

    def _split(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Slip coordinates (m, 2), slips γ (m,) and slip directions (m, 3) from the unknowns x of `slip_system`."""
        p, q = len(self.slide), len(self.frictional)
        coordinates, slips, directions = np.zeros((self.m, 2)), np.zeros(self.m), np.zeros((self.m, 3))
        coordinates[self.slide] = x[: 2 * p].reshape(p, 2)
        slips[self.frictional] = x[2 * p : 2 * p + q]
        directions[self.frictional] = x[2 * p + q :].reshape(q, 3)
        return coordinates, slips, directions

    def onset_directions(self, forces: FloatArray, normals: FloatArray) -> FloatArray:
        """(m, 3) the direction a node starts sliding in: opposite its tangential force, or where
        that vanishes (at the cone's apex) opposite the tangential part of its sticking force rate."""
        directions = np.zeros((self.m, 3))
        for source in (self.base_force_rates, forces):
            tangential = source - np.einsum("ij,ij->i", source, normals)[:, None] * normals
            size = np.linalg.norm(tangential, axis=1)
            use = size > TOLERANCES.direction * self.force_scale
            directions[use] = -tangential[use] / size[use, None]
        return directions

    def solve_sliding(
        self, rho: float, base: _Snapshot | None, guess: _Snapshot | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray, SlipGeometry]:
        """Slip coordinates (m, 2), slips (m,) and slip directions (m, 3) at ρ by damped Newton on the
        step from `base` (None: the interval's start), and the geometry and forces there (positions,
        normals, derivatives, normal derivatives, forces). Newton starts from `guess` (a solution of
        the same step at a nearby ρ, its slip coordinates moved on by its rates) if given, else
        from `base` and its rates."""
        zeros = np.zeros((self.m, 2))
        if len(self.slide) == 0:
            geometry = self.geometry(rho, zeros)
            return zeros, np.zeros(self.m), np.zeros((self.m, 3)), geometry + (self.forces(geometry[0], rho),)
        if guess is not None:
            coordinates = guess.coordinates + guess.coordinate_rates * (rho - guess.rho)
            slips, directions = guess.slips, guess.directions
        elif base is None:
            coordinates, slips = zeros, np.zeros(self.m)
            directions = self._start_directions()
        else:
            coordinates = base.coordinates + base.coordinate_rates * (rho - base.rho)
            slips = base.slip_rates * (rho - base.rho)
            directions = base.directions
        start = self._step_start(base)

        def evaluate(x: FloatArray) -> tuple[SlipGeometry, FloatArray, SlipJacobian]:
            values, residual, jacobian, _ = slip_system(self, rho, *self._split(x), start)
            return values, residual, jacobian

        start_x = self._unknowns(coordinates, slips, directions)
        # Full Newton steps first (near the cone's apex the system is ill-conditioned and a monotone
        # line search stalls where full steps converge); if they do not, a damped search from the guess.
        best: tuple[float, FloatArray | None, SlipGeometry | None] = (np.inf, None, None)
        first = evaluate(start_x)
        # The norm is a float64 (a float); numpy's stubs say floating, which max() below cannot compare with a float.
        initial: float = np.linalg.norm(first[1])  # type: ignore[assignment]
        for damped in (False, True):
            x = start_x
            values, residual, jacobian = first
            for _ in range(50):
                size = np.max(np.abs(residual))
                if size <= TOLERANCES.slip_residual:
                    return (*self._split(x), values)
                if size < best[0]:
                    best = (size, x, values)
                try:
                    step = _solve_slip_system(self.layout, jacobian, -residual)
                except np.linalg.LinAlgError:
                    break
                if not (np.all(np.isfinite(step)) and np.max(np.abs(step)) <= TOLERANCES.max_slip_step):
                    break
                shrink = 1.0
                while True:
                    trial = self._unit_directions(x + shrink * step)
                    trial_values, trial_residual, trial_jacobian = evaluate(trial)
                    if not damped or np.linalg.norm(trial_residual) < np.linalg.norm(residual) or shrink <= 1e-3:
                        break
                    shrink *= 0.5
                x, values, residual, jacobian = trial, trial_values, trial_residual, trial_jacobian
                if not (np.all(np.isfinite(residual)) and np.linalg.norm(residual) <= 1e3 * max(initial, TOLERANCES.slip_residual)):
                    break
                if np.max(np.abs(shrink * step)) < 1e-15:
                    break
        if best[0] <= TOLERANCES.slip_accept:
            _, best_x, best_values = best
            assert best_x is not None and best_values is not None  # a finite best size came with them
            return (*self._split(best_x), best_values)
        node = int(self.state.nodes[self._row_node(int(np.argmax(np.abs(residual))))])
        raise NonConvergenceError(f"slip equations did not converge at parameter {rho:.12g} (node {node})", node=node, event="slide")

    def _step_start(self, base: _Snapshot | None) -> FloatArray:
        """(m, 3) body-relative positions a step from `base` starts at (None: the interval's start)."""
        return self.state.relative if base is None else base.positions - self.centers(base.rho)[self.state.body]

    def _unit_directions(self, x: FloatArray) -> FloatArray:
        """x with each slip direction ŝ scaled to unit length (|ŝ| = 1 is one of the equations; its
        quadratic term would otherwise make full Newton steps overshoot)."""
        p, q = len(self.slide), len(self.frictional)
        directions = x[2 * p + q :].reshape(q, 3)
        lengths = np.linalg.norm(directions, axis=1, keepdims=True)
        return np.concatenate([x[: 2 * p + q], (directions / np.where(lengths > 0, lengths, 1.0)).ravel()])

    def _row_node(self, row: int) -> int:
        """The contact row t whose equation is row `row` of `slip_system`."""
        p, q = len(self.slide), len(self.frictional)
        if row < 2 * p:
            return int(self.slide[row // 2])
        row -= 2 * p
        return int(self.frictional[row // 2 if row < 2 * q else (row - 2 * q) % q])

    def _start_directions(self) -> FloatArray:
        """Slip directions (m, 3) at the interval's start: opposite the tangential force (a slider's
        force is on its cone opposite its slip, f⊥ = −μ f_n ŝ); where that force vanishes (at the
        cone's apex), the slider's own slip velocity's if it has a clear one (over 1e-9 m per unit
        parameter), else opposite its sticking force rate (`onset_directions`)."""
        directions = self.onset_directions(self.state.forces, self.stick_normals)
        velocities = self.state.slip_velocities
        if velocities is not None:
            tangential = self.state.forces - np.einsum("ij,ij->i", self.state.forces, self.stick_normals)[:, None] * self.stick_normals
            speed = np.linalg.norm(velocities, axis=1)
            use = (np.linalg.norm(tangential, axis=1) <= TOLERANCES.direction * self.force_scale) & (speed > TOLERANCES.at_limit)
            directions[use] = velocities[use] / speed[use, None]
        return directions

    def rate_system(self, snap: _Snapshot) -> tuple[SlipJacobian, FloatArray]:
        """∂R/∂x and ∂R/∂ρ of `slip_system` for a step starting at the snapshot (Δq = 0, γ = 0): the
        rate problem there, ẋ = −J⁻¹ ∂R/∂ρ while every slider goes on sliding.

        A slider at the cone's apex (`_apex_rows`) leaves its direction's rate undetermined (its
        friction rows lose their ŝ-columns): for it the direction is held at the instant
        (ṡ·(n̂ × ŝ) = 0) and only the cone's magnitude is kept, ŝ·d(f⊥ + μ f_n ŝ)/dρ = 0, as on a
        slip of fixed direction.
        """
        _, _, jacobian, rates = slip_system(self, snap.rho, snap.coordinates, np.zeros(self.m), snap.directions, self._step_start(snap))
        apex = np.flatnonzero(self._apex_rows(snap))
        if not len(apex):
            return jacobian, rates
        p = len(self.slide)
        coupled, own = jacobian.coupled.copy(), jacobian.own.copy()
        for k in apex:
            t = self.frictional[k]
            s, basis = snap.directions[t], self.state.slip_basis[t]
            pair, rows = 2 * p + 2 * k + np.arange(2), 2 * k + np.arange(2)  # its friction rows in R and in `coupled`
            weights = basis @ s
            coupled[rows[0]], own[k, 0], rates[pair[0]] = weights @ coupled[rows], weights @ own[k], weights @ rates[pair]
            coupled[rows[1]], own[k, 1], rates[pair[1]] = 0.0, 0.0, 0.0
            own[k, 1, 1:] = np.cross(snap.normals[t], s)
        return replace(jacobian, coupled=coupled, own=own), rates

    def _cone_sizes(self, snap: _Snapshot) -> FloatArray:
        """(f,) μ f_n of the frictional sliders, per force scale."""
        rows = self.frictional
        sizes: FloatArray = self.mu[rows] * np.einsum("ij,ij->i", snap.forces[rows], snap.normals[rows]) / self.force_scale
        return sizes

    def _apex_rows(self, snap: _Snapshot) -> BoolArray:
        """(f,) which frictional sliders are at the cone's apex, μ f_n ≤ TOLERANCES.apex of the force
        scale (as a node that has just joined with no force): their slip direction is not
        determined by their force."""
        at_apex: BoolArray = self._cone_sizes(snap) <= TOLERANCES.apex
        return at_apex

    def snapshot(self, rho: float, base: _Snapshot | None = None, guess: _Snapshot | None = None) -> _Snapshot:
        """The configuration at ρ, its sliders stepped from `base` (a snapshot at ρ_b ≤ ρ; None: the
        interval's start), Newton started from `guess` if given (`solve_sliding`)."""
        coordinates, slips, directions, (positions, normals, derivatives, normal_derivatives, forces) = self.solve_sliding(rho, base, guess)
        load_factor = self.load_factor(rho)
        modes = self.blocks.E.T @ (positions - self.rest).ravel() + load_factor * self.load_modes
        snap = _Snapshot(
            rho,
            load_factor,
            coordinates,
            positions,
            forces,
            normals,
            np.zeros((self.m, 2)),
            np.zeros(self.m),
            directions,
            self.node_velocity,
            self.base_force_rates,
            np.zeros((self.m, 3)),
            modes,
            slips,
        )
        if len(self.slide):
            jacobian, rates = self.rate_system(snap)
            coordinate_rates, slip_rates, _ = self._split(_solve_slip_system(self.layout, jacobian, -rates))
            cone = self._cone_sizes(snap)
            apex = self.frictional[cone <= TOLERANCES.apex]
            if np.any(np.abs(cone) <= TOLERANCES.apex):
                # The direction a slider leaves the apex in is fixed by its slip, not by its
                # (vanishing) force: the rates are those of a short step (a forward difference of
                # the implicit solution) from the rates with the direction held, unless that step
                # does not solve or ends on the branch where an apex slider's friction would drive
                # its slip (γ < 0): then the rates with the direction held. Only a slider at the
                # apex needs the step; one in tension is past its release (a snapshot beyond an
                # event B, which only brackets it) and keeps the rates with its direction held.
                h = TOLERANCES.apex_step * self.length
                try:
                    stepped = self.solve_sliding(rho + h, replace(snap, coordinate_rates=coordinate_rates, slip_rates=slip_rates))
                except NonConvergenceError:
                    log.debug("no apex step at parameter %.12g: rates with the onset direction held", rho)
                else:
                    if np.all(stepped[1][apex] >= 0.0):
                        coordinate_rates, slip_rates = (stepped[0] - coordinates) / h, stepped[1] / h
            snap = self._with_rates(snap, coordinate_rates, slip_rates, derivatives, normal_derivatives)
        return snap

    def along_path(self, snap: _Snapshot, base: _Snapshot | None) -> _Snapshot:
        """`snap` (stepped from `base`) with the ρ-derivatives of its step's solution: the rates along
        the path ρ ↦ snapshot(ρ, base) that Newton on an event function follows. The snapshot's own
        rates are those of a step starting at it, which differ from these by O(ρ − ρ_b)."""
        if not len(self.slide):
            return snap
        values, _, jacobian, rates = slip_system(self, snap.rho, snap.coordinates, snap.slips, snap.directions, self._step_start(base))
        coordinate_rates, _, _ = self._split(_solve_slip_system(self.layout, jacobian, -rates))
        return self._with_rates(snap, coordinate_rates, snap.slip_rates, values[2], values[3])

    def _with_rates(
        self, snap: _Snapshot, coordinate_rates: FloatArray, slip_rates: FloatArray, derivatives: FloatArray, normal_derivatives: FloatArray
    ) -> _Snapshot:
        """`snap` with the sliders' coordinate rates (m, 2) and slip rates (m,), and the node, force
        and normal rates they give (derivatives, normal_derivatives: (m, 2, 3) ∂q/∂ξ, ∂n̂/∂ξ)."""
        position_rates = self.node_velocity + np.einsum("mj,mji->mi", coordinate_rates, derivatives)
        return replace(
            snap,
            coordinate_rates=coordinate_rates,
            slip_rates=slip_rates,
            position_rates=position_rates,
            force_rates=(self.blocks.C @ position_rates.ravel() + self.load_rate * self.load_forces).reshape(-1, 3),
            normal_rates=np.einsum("mj,mji->mi", coordinate_rates, normal_derivatives),
        )

    def free_points(self, snap: _Snapshot, rows: IntArray | list[int] | slice = slice(None)) -> tuple[FloatArray, FloatArray]:
        """Positions (s, 3) of the free candidate nodes (or of `rows` of them) and their rates per unit ρ.

        A free node moves by K⁺[:, c] f̄ + λD + Q b with b = Eᵀ δ̄ + λ b_L (5.6, 5.10).
        """
        config = self.config
        flexibility, rigid, deflection = config.free_flexibility, config.free_modes, config.free_deflection
        if not isinstance(rows, slice):
            dofs = (3 * np.asarray(rows)[:, None] + np.arange(3)).ravel()
            flexibility, rigid, deflection = flexibility[dofs], rigid[dofs], deflection[dofs]
        mode_rates = self.blocks.E.T @ snap.position_rates.ravel() + self.load_rate * self.load_modes
        displacement = flexibility @ snap.forces.ravel() + rigid @ snap.modes + snap.load_factor * deflection
        rate = flexibility @ snap.force_rates.ravel() + rigid @ mode_rates + self.load_rate * deflection
        return config.free_rest[rows] + displacement.reshape(-1, 3), rate.reshape(-1, 3)

    # -- event functions, dimensionless, positive while the configuration is valid
    def _build_labels(self) -> None:
        """Type, node id, body index and row (contact row t, or free-node index) of each `event_values` entry."""
        m, frictional, free = self.m, self.frictional, self.free
        nodes, bodies = self.state.nodes, self.state.body
        per_node = np.repeat(np.arange(m)[:, None], 2, axis=1)[self._contact_mask]
        kinds = [np.array([["B", "C"]] * m).reshape(m, 2)[self._contact_mask], np.full(len(frictional), "D")]
        rows = [per_node, frictional]
        for _ in self.problem.bodies:
            kinds.append(np.full(len(free), "A"))
            rows.append(np.arange(len(free)))
        self._label_kinds = np.concatenate(kinds)
        self._label_rows = np.concatenate(rows).astype(np.int64)
        contact = len(self._label_kinds) - len(free) * len(self.problem.bodies)
        free_body = np.repeat(np.arange(len(self.problem.bodies)), len(free))
        self._label_nodes = np.concatenate([nodes[self._label_rows[:contact]], free[self._label_rows[contact:]]])
        self._label_bodies = np.concatenate([bodies[self._label_rows[:contact]], free_body]).astype(np.int64)

    def label(self, index: int) -> EventLabel:
        """(type, node id, body index) of entry `index` of `event_values` (fixed per interval)."""
        if self._label_kinds is None:
            self._build_labels()
        assert self._label_kinds is not None  # built above
        kind = cast(EventType, str(self._label_kinds[index]))  # the kinds are "A", "B", "C", "D" (_build_labels)
        return (kind, int(self._label_nodes[index]), int(self._label_bodies[index]))

    def event_values(self, snap: _Snapshot) -> FloatArray:
        """B: f_n; C: μf_n − |f_t| (per force scale); D: slip rate (slip over the phase's length per
        size); A: gap (per size). Positive while the configuration is valid."""
        f_n = np.einsum("ij,ij->i", snap.forces, snap.normals)
        tangential = np.linalg.norm(snap.forces - f_n[:, None] * snap.normals, axis=1)
        per_node = np.column_stack([f_n, self.mu * f_n - tangential]) / self.force_scale
        parts = [per_node[self._contact_mask]]
        parts.append(snap.slip_rates[self.frictional] * self.length)
        if len(self.free):
            points, _ = self.free_points(snap)
            centers = self.centers(snap.rho)
            for k, body in enumerate(self.problem.bodies):
                parts.append(body.shape.gap(points - centers[k]) / self.size)
        return np.concatenate(parts)

    def event_value(self, snap: _Snapshot, index: int) -> tuple[float, float]:
        """Entry `index` of `event_values` and its derivative in ρ (NaN for D, whose rate needs ξ̈)."""
        kind, _, k = self.label(index)
        t = int(self._label_rows[index])
        if kind == "A":
            point, rate = self.free_points(snap, [t])
            relative = point - self.centers(snap.rho)[k]
            shape = self.problem.bodies[k].shape
            return float(shape.gap(relative)[0]) / self.size, float(shape.gap_rate(relative, rate - self.velocities[k])[0]) / self.size
        if kind == "D":
            return float(snap.slip_rates[t] * self.length), float("nan")
        force, normal, rate, normal_rate = snap.forces[t], snap.normals[t], snap.force_rates[t], snap.normal_rates[t]
        f_n = force @ normal
        rate_n = rate @ normal + force @ normal_rate
        if kind == "B":
            return float(f_n) / self.force_scale, float(rate_n) / self.force_scale
        tangential = force - f_n * normal
        tangential_rate = rate - rate_n * normal - f_n * normal_rate
        size = np.linalg.norm(tangential)
        size_rate = tangential @ tangential_rate / size if size > 0 else np.linalg.norm(tangential_rate)
        return float(self.mu[t] * f_n - size) / self.force_scale, float(self.mu[t] * rate_n - size_rate) / self.force_scale

    def affine_roots(self, snap: _Snapshot, horizon: float) -> list[EventRoot]:
        """Exact next roots (ρ, type, node, body) when every contact node sticks (affine forces and points)."""
        roots: list[EventRoot] = []
        nodes, bodies = self.state.nodes, self.state.body
        for t in range(self.m):
            normal = snap.normals[t]
            f_n, df_n = snap.forces[t] @ normal, snap.force_rates[t] @ normal
            if df_n < 0 and f_n > 0:
                roots.append((-f_n / df_n, "B", int(nodes[t]), int(bodies[t])))
            tangential = snap.forces[t] - f_n * normal
            tangential_rate = snap.force_rates[t] - df_n * normal
            root = _cone_exit(self.mu[t], f_n, df_n, tangential, tangential_rate)
            if root is not None:
                roots.append((root, "C", int(nodes[t]), int(bodies[t])))
        if len(self.free):
            points, rates = self.free_points(snap)
            centers = self.centers(snap.rho)
            for k, body in enumerate(self.problem.bodies):
                entry = body.shape.entry_parameter(points - centers[k], rates - self.velocities[k])
                for q in np.flatnonzero(entry <= horizon):
                    roots.append((float(entry[q]), "A", int(self.free[q]), k))
        return [(snap.rho + s, kind, node, body) for s, kind, node, body in roots if s <= horizon]


def _state_at(interval: _Interval, snap: _Snapshot) -> SolidState:
    """The state at a snapshot, its field deferred (`DeferredField`)."""
    state = interval.state
    centers = interval.centers(snap.rho)
    field = DeferredField(interval.problem.reduction, interval.dofs, snap.forces.ravel(), snap.modes, snap.load_factor, interval.deflection)
    relative = snap.positions - centers[state.body]
    # Sliders restart their slip coordinates from here, in the tangents of where they are.
    basis = state.slip_basis.copy()
    for _, shape, rows in interval.groups:
        basis[rows] = shape.tangent_basis(relative[rows])
    slip_velocities = np.zeros_like(relative)
    slip_velocities[interval.frictionless] = (snap.position_rates - interval.node_velocity)[interval.frictionless]
    rows = interval.frictional
    slip_velocities[rows] = interval.size * snap.slip_rates[rows, None] * snap.directions[rows]
    return replace(
        state,
        parameter=snap.rho,
        load_factor=snap.load_factor,
        centers=centers,
        slip_basis=basis,
        relative=relative,
        forces=snap.forces,
        displacement_field=field,
        slip_velocities=slip_velocities,
    )
