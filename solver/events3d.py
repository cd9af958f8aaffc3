"""Event-driven quasi-static frictional contact of a solid under gravity (thesis §5.4.1–5.4.2).

The 3D counterpart of `solver.events` (same structure: intervals of fixed contact configuration,
events located exactly, zero-length cascades settled at once). Rigid bodies — hemispherical
fingertips and the table plane (`solver.tips3d`) — translate with velocities per unit parameter
ρ, and the gravity load L may be ramped with it (load factor λ(ρ) = λ₀ + λ′(ρ − ρ₀)), which is how
the resting configuration is found. Contact forces (5.10) are

    f̄ = C(δ̄ − λD̄) − λ E QᵀL = C δ̄ + λ f̄_g,

the field (5.6) Δ = K⁺[:, c] f̄ + λD + Q b with b = Eᵀ δ̄ + λ b_g (see `solver.reduced`).

Each contact node sticks (moves with its body) or slides on the body's surface with its slip
direction fixed at onset, one coordinate per node: the great-circle angle θ of (5.12) on a
fingertip, the distance d along α̂ of (5.11) on the table; two on a frictionless body (the
plane's two translations, or the gnomonic coordinates of `solver.tips3d` on a tip, with the
tangential force f·∂q/∂ξ = 0). A sliding node's friction opposes its slip with the full cone
value: f·ŝ = −μ f·n̂ with ŝ the unit slip direction (as in the 2D engine); while the tangential
force is aligned with −ŝ this is the cone boundary of (5.11), (5.13), (1 + μ²)(f·n̂)² = f·f,
and event R below keeps it within
`max_misalignment_deg` of alignment, so |f_t| ≤ μ f·n̂ / cos(max_misalignment_deg). Unlike the
norm form, this equation stays solvable when the force turns or vanishes (a breaking slider). The
slip system is solved by damped Newton seeded from the previous sample (continuation in ρ); when
it fails, the last solvable ρ is found by bisection.

Events: **A** a free surface node reaches a body; **B** a contact node's normal force reaches zero;
**C** a sticking node's force reaches its cone; **D** a sliding node's slip rate reaches zero.
With every node sticking, forces and free-node positions are affine in ρ: B and table A have linear
roots, C (|f_t|² = μ²f_n², a quadratic) and tip A (a sphere) closed-form quadratic roots. With
sliding nodes the event functions are bracketed on samples of `step_fraction`·length and refined
by Brent.

Fixing a slip direction at onset (as the thesis does) approximates maximum dissipation; when the
tangential force turns away from it, (5.11)/(5.13) in one coordinate can lose its solution (the
force component across the slip cannot be relaxed). So a fifth configuration update is located
like the events: **R** (re-alignment), when the angle between a sliding node's tangential force and
the opposite of its slip direction reaches `max_misalignment_deg`, the slip direction is reset
opposite the current tangential force, as at an onset. The angle never exceeds the bound.

Ties closer than `tie_fraction`·length are processed together in the order (type, body,
node). A contact set that no longer fixes the rigid motions (fewer than three non-collinear
nodes, Theorem 5.3.1) ends the run with `stopped` = "underconstrained ...".
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Literal, Sequence

import numpy as np
from scipy.optimize import brentq
from threadpoolctl import threadpool_limits

from solver.events import AdvanceStopped, NonConvergenceError
from solver.reduced import ContactBlocks, ContactReduction
from solver.tips3d import ContactShape

EventType = Literal["A", "B", "C", "D", "R"]
EVENT_ORDER = {"A": 0, "B": 1, "C": 2, "D": 3, "R": 4}
DEFAULT_MISALIGNMENT_DEG = 10.0
"""Largest angle between a sliding node's tangential force and −(its fixed slip direction) before "R"."""

__all__ = [
    "AdvanceStopped",
    "Body",
    "ContactSolution",
    "ContactEvent3D",
    "NonConvergenceError",
    "SolidAdvance",
    "SolidProblem",
    "SolidState",
    "advance_solid",
    "contact_solution",
    "initial_solid_state",
    "slip_opposition",
]


@dataclass(frozen=True)
class Body:
    """A rigid contact body: its shape and Coulomb coefficient μ (0: frictionless)."""

    name: str
    shape: ContactShape
    mu: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mu) and self.mu >= 0.0):
            raise ValueError(f"mu of body {self.name} must be finite and >= 0, got {self.mu}")


@dataclass(frozen=True, eq=False)
class SolidProblem:
    """What stays fixed: the factored solid, its candidate contact nodes, the bodies and the load.

    candidates: (s,) surface node ids that may come into contact; load: (3n,) body force, N.
    realignment_floor: sliders whose tangential force is below this fraction of the largest normal
    force on the same body are not re-aligned (event R): on a node that carries almost no load the
    force turns fast, its direction does not matter and re-aligning it would cost an event every
    few degrees; the friction law then holds within the misalignment bound or within this absolute
    tolerance (0, the default: re-align every slider).
    """

    reduction: ContactReduction
    candidates: np.ndarray
    bodies: tuple[Body, ...]
    load: np.ndarray
    realignment_floor: float = 0.0

    @property
    def rest(self) -> np.ndarray:
        return self.reduction.nodes


@dataclass(frozen=True, eq=False)
class SolidState:
    """The solid and its contacts at one parameter value.

    load_factor: λ, the fraction of the load applied
    centers: (b, 3) body reference points (tip centres; a point of the table plane), metres
    nodes: (m,) contact node ids; body: (m,) index of the body each touches
    slip_dofs: (m,) slip coordinates of each node: 0 sticking, 1 sliding, 2 sliding frictionlessly
    slip_basis: (m, 2, 3) the fixed slip directions (tip: row 0 the axis N̂ of 5.12; table: α̂ of 5.11;
        frictionless: both rows, the tangents at onset)
    relative: (m, 3) node position relative to its body's reference point, metres
    forces: (m, 3) force each body exerts on each contact node, newtons
    displacements: (n, 3) nodal displacement field, metres
    """

    parameter: float
    load_factor: float
    centers: np.ndarray
    nodes: np.ndarray
    body: np.ndarray
    slip_dofs: np.ndarray
    slip_basis: np.ndarray
    relative: np.ndarray
    forces: np.ndarray
    displacements: np.ndarray

    @property
    def sliding(self) -> np.ndarray:
        return self.slip_dofs > 0

    def contacts_of(self, body: int) -> np.ndarray:
        return self.nodes[self.body == body]

    def all_sliding(self, body: int) -> bool:
        """True when the body touches the solid and every one of its contact nodes slides."""
        mine = self.body == body
        return bool(np.any(mine) and np.all(self.slip_dofs[mine] > 0))

    def body_force(self, body: int) -> np.ndarray:
        """Total force (3,) the body exerts on the solid, newtons."""
        return self.forces[self.body == body].sum(axis=0)


@dataclass(frozen=True)
class ContactEvent3D:
    type: EventType
    body: str
    node: int
    parameter: float


@dataclass(frozen=True, eq=False)
class SolidAdvance:
    """The outcome of `advance_solid`: final state, events, frames (start, one per event time, end)."""

    state: SolidState
    events: tuple[ContactEvent3D, ...]
    frames: tuple[SolidState, ...]
    frame_events: tuple[tuple[int, ...], ...]
    stopped: str | None


class _Underconstrained(Exception):
    """The contact set does not fix the rigid motions (raised from ContactReduction.blocks)."""


def initial_solid_state(
    problem: SolidProblem,
    centers: np.ndarray,
    contacts: Sequence[Sequence[int]],
    displacements: np.ndarray | None = None,
    load_factor: float = 0.0,
    parameter: float = 0.0,
) -> SolidState:
    """Body k touching the solid (displaced by `displacements`, default none) at nodes contacts[k], all
    sticking (sliding on a frictionless body).

    Each contact node is put on its body's surface (its nearest surface point); forces and the
    field are then computed for the load factor given.
    """
    centers = np.asarray(centers, dtype=float)
    if centers.shape != (len(problem.bodies), 3):
        raise ValueError(f"centers must have shape ({len(problem.bodies)}, 3), got {centers.shape}")
    if len(contacts) != len(problem.bodies):
        raise ValueError(f"contacts: need one node list per body ({len(problem.bodies)}), got {len(contacts)}")
    field = np.zeros_like(problem.rest) if displacements is None else np.asarray(displacements, dtype=float)
    nodes = np.concatenate([np.asarray(c, dtype=np.int64) for c in contacts])
    body = np.concatenate([np.full(len(c), k) for k, c in enumerate(contacts)]).astype(np.int64)
    points = problem.rest[nodes] + field[nodes]
    relative = np.array([problem.bodies[k].shape.project(p - centers[k]) for p, k in zip(points, body)]).reshape(-1, 3)
    frictionless = np.array([problem.bodies[k].mu == 0.0 for k in body], dtype=bool)
    slip_basis = np.zeros((len(nodes), 2, 3))
    for t in np.flatnonzero(frictionless):
        slip_basis[t] = problem.bodies[body[t]].shape.slip_basis(relative[t], np.zeros(3), True)
    state = SolidState(
        parameter=float(parameter),
        load_factor=float(load_factor),
        centers=centers,
        nodes=nodes,
        body=body,
        slip_dofs=np.where(frictionless, 2, 0).astype(np.int64),
        slip_basis=slip_basis,
        relative=relative,
        forces=np.zeros((len(nodes), 3)),
        displacements=field,
    )
    return _recompute(problem, 1.0, state)


def slip_opposition(problem: SolidProblem, state: SolidState) -> np.ndarray:
    """For each frictionally sliding node, cos of the angle between its tangential force and −(slip direction).

    The slip direction is fixed at onset (an approximation of maximum dissipation); 1 means the
    friction force exactly opposes the slip, > 0 that it opposes it. Returns (p,) in node order.
    """
    values = []
    for t in np.flatnonzero(state.slip_dofs == 1):
        shape = problem.bodies[state.body[t]].shape
        _, derivative, _ = shape.slide(state.relative[t][None], state.slip_basis[t][None], np.zeros((1, 2)))
        direction = derivative[0, 0] / np.linalg.norm(derivative[0, 0])
        normal = shape.normal(state.relative[t][None])[0]
        force = state.forces[t]
        tangential = force - (force @ normal) * normal
        values.append(float(-(tangential @ direction) / max(np.linalg.norm(tangential), 1e-300)))
    return np.array(values)


@dataclass(frozen=True, eq=False)
class ContactSolution:
    """Forces and field with every contact node held where it is (5.6, 5.10).

    forces, normals: (m, 3) per contact node, N and unit; free_nodes: (s,) candidate nodes not in
    contact and free_points: (s, 3) their positions, m; displacements: (n, 3), m.
    """

    forces: np.ndarray
    normals: np.ndarray
    free_nodes: np.ndarray
    free_points: np.ndarray
    displacements: np.ndarray


def contact_solution(problem: SolidProblem, state: SolidState) -> ContactSolution:
    """Solve with the state's contact nodes fixed at their current positions under its load factor.

    Raises ValueError when the contact set does not fix the rigid motions (Theorem 5.3.1).
    """
    m = len(state.nodes)
    held = replace(state, slip_dofs=np.zeros(m, dtype=np.int64), slip_basis=np.zeros((m, 2, 3)))
    try:
        interval = _Interval(problem, held, np.zeros_like(state.centers), 0.0)
    except _Underconstrained as error:
        raise ValueError(str(error)) from None
    snap = interval.snapshot(state.parameter, np.zeros((m, 2)))
    points, _ = interval.free_points(snap)
    return ContactSolution(snap.forces, snap.normals, interval.free, points, _state_at(interval, snap).displacements)


# --------------------------------------------------------------------------- one interval


@dataclass(frozen=True, eq=False)
class _Snapshot:
    """Everything at one ρ inside an interval (fixed contact configuration)."""

    rho: float
    load_factor: float
    coordinates: np.ndarray  # (m, 2) slip coordinates ξ (zero for sticking nodes)
    positions: np.ndarray  # (m, 3)
    forces: np.ndarray  # (m, 3)
    normals: np.ndarray  # (m, 3)
    coordinate_rates: np.ndarray  # (m, 2) dξ/dρ
    position_rates: np.ndarray  # (m, 3)
    force_rates: np.ndarray  # (m, 3)
    slip_tangents: np.ndarray  # (m, 3) dposition/dξ₀ (zero for sticking nodes)


class _Interval:
    """The fixed contact configuration between two events, evaluated at any ρ."""

    def __init__(self, problem: SolidProblem, state: SolidState, velocities: np.ndarray, load_rate: float) -> None:
        self.problem = problem
        self.state = state
        self.velocities = np.asarray(velocities, dtype=float)
        self.load_rate = float(load_rate)
        red: ContactReduction = problem.reduction
        try:
            self.blocks: ContactBlocks = red.blocks(state.nodes)
        except ValueError as error:
            raise _Underconstrained(str(error)) from None
        m = len(state.nodes)
        self.m = m
        C, E, H = self.blocks.C, self.blocks.E, self.blocks.H
        self.dofs = red.contact_dofs(state.nodes)
        deflection = red.load_deflection(problem.load)
        rigid_load = red.rigid_modes.T @ problem.load
        self.load_forces = -(C @ deflection[self.dofs] + E @ rigid_load)
        self.load_modes = -(E.T @ deflection[self.dofs] + H @ rigid_load)
        self.deflection = deflection
        self.rest = problem.rest[state.nodes]
        self.node_velocity = self.velocities[state.body]
        bodies = problem.bodies
        self.shapes = [bodies[k].shape for k in state.body]
        self.mu = np.array([bodies[k].mu for k in state.body])
        self.mask = np.arange(2)[None, :] < state.slip_dofs[:, None]
        self.slide = np.flatnonzero(state.slip_dofs > 0)
        self.frictional = np.flatnonzero(state.slip_dofs == 1)
        self.stick = np.flatnonzero(state.slip_dofs == 0)
        self.groups = []  # (body index, shape, sliding rows of that body)
        for k, body in enumerate(bodies):
            rows = self.slide[state.body[self.slide] == k]
            if len(rows):
                self.groups.append((k, body.shape, rows))
        self.stick_normals = np.zeros((m, 3))
        for k, body in enumerate(bodies):
            rows = np.flatnonzero(state.body == k)
            if len(rows):
                self.stick_normals[rows] = body.shape.normal(state.relative[rows])
        free = np.setdiff1d(problem.candidates, state.nodes)
        self.free = free
        free_dofs = (3 * free[:, None] + np.arange(3)).ravel()
        modes = red.rigid_modes[free_dofs]
        flexibility = red.flexibility_block(free_dofs, self.dofs)
        self.free_map = flexibility @ C + modes @ E.T
        self.free_load = flexibility @ self.load_forces + deflection[free_dofs] + modes @ self.load_modes
        self.free_rest = problem.rest[free]
        self.force_scale = 1.0
        self.length = 1.0
        self.cos_misalignment = float(np.cos(np.radians(DEFAULT_MISALIGNMENT_DEG)))
        self._labels: list[tuple[EventType, int, int]] | None = None
        # Row-major (node, [B, C]) entries of event_values: C only for sticking nodes.
        self._contact_mask = np.column_stack([np.ones(m, bool), state.slip_dofs == 0])
        self.size = float(np.ptp(problem.rest, axis=0).max())

    # -- kinematics
    def centers(self, rho: float) -> np.ndarray:
        return self.state.centers + self.velocities * (rho - self.state.parameter)

    def load_factor(self, rho: float) -> float:
        return self.state.load_factor + self.load_rate * (rho - self.state.parameter)

    def geometry(self, rho: float, coordinates: np.ndarray):
        """Positions (m, 3), normals (m, 3), dposition/dξ (m, 2, 3), dnormal/dξ (m, 2, 3)."""
        centers = self.centers(rho)
        relative = self.state.relative.copy()
        normals = self.stick_normals.copy()
        derivatives = np.zeros((self.m, 2, 3))
        normal_derivatives = np.zeros((self.m, 2, 3))
        for _, shape, rows in self.groups:
            position, derivative, normal_derivative = shape.slide(
                self.state.relative[rows], self.state.slip_basis[rows], coordinates[rows]
            )
            relative[rows] = position
            normals[rows] = shape.normal(position)
            derivatives[rows] = derivative
            normal_derivatives[rows] = normal_derivative
        return centers[self.state.body] + relative, normals, derivatives, normal_derivatives

    def forces(self, positions: np.ndarray, load_factor: float) -> np.ndarray:
        return (self.blocks.C @ (positions - self.rest).ravel() + load_factor * self.load_forces).reshape(-1, 3)

    # -- sliding nodes
    def _residual(self, forces: np.ndarray, normals: np.ndarray, derivatives: np.ndarray) -> np.ndarray:
        """(m, 2): f·ŝ + μ f·n̂ for frictional sliders (column 0), f·∂q/∂ξ for frictionless ones; per force scale."""
        residual = np.zeros((self.m, 2))
        rows = self.frictional
        direction = derivatives[rows, 0] / np.linalg.norm(derivatives[rows, 0], axis=1, keepdims=True)
        residual[rows, 0] = np.einsum("ij,ij->i", forces[rows], direction + self.mu[rows, None] * normals[rows])
        for t in np.flatnonzero(self.state.slip_dofs == 2):
            residual[t] = derivatives[t] @ forces[t]
        return residual / self.force_scale

    def _residual_weights(self, forces: np.ndarray, normals: np.ndarray, derivatives: np.ndarray, normal_derivatives: np.ndarray):
        """Per residual entry (in mask order): the row, the force weight (3,), and the extra ∂/∂ξ_own term."""
        weights, extra, rows = [], [], []
        for t, j in zip(*np.nonzero(self.mask)):
            if self.state.slip_dofs[t] == 1:
                speed = np.linalg.norm(derivatives[t, 0])
                direction = derivatives[t, 0] / speed
                weights.append(direction + self.mu[t] * normals[t])
                # On a tip ŝ turns with θ: dŝ/dθ = −n̂ and dn̂/dθ = ŝ (unit sphere); on the table both are fixed.
                turning = normal_derivatives[t, 0] @ normal_derivatives[t, 0] > 0
                extra.append(forces[t] @ (self.mu[t] * direction - normals[t]) if turning else 0.0)
            else:
                # f·∂²q/∂ξ² = −(f·n̂)(∂q/∂ξ·∂n̂/∂ξ) once f is normal (∂q/∂ξ ⟂ n̂): zero on a plane.
                weights.append(derivatives[t, j])
                extra.append(-(forces[t] @ normals[t]) * (derivatives[t, j] @ normal_derivatives[t, j]))
            rows.append(t)
        return np.array(rows, dtype=np.int64), np.array(weights).reshape(-1, 3), np.array(extra)

    def _jacobian(self, forces, normals, derivatives, normal_derivatives):
        rows, weights, extra = self._residual_weights(forces, normals, derivatives, normal_derivatives)
        columns = np.nonzero(self.mask)
        q = len(rows)
        tangent_matrix = np.zeros((3 * self.m, q))
        for c, (t, j) in enumerate(zip(*columns)):
            tangent_matrix[3 * t : 3 * t + 3, c] = derivatives[t, j]
        force_derivatives = (self.blocks.C @ tangent_matrix).reshape(self.m, 3, q)
        jacobian = np.einsum("ei,eiq->eq", weights, force_derivatives[rows])
        jacobian[np.arange(q), np.arange(q)] += extra
        return jacobian / self.force_scale, rows, weights

    def solve_sliding(self, rho: float, guess: np.ndarray) -> np.ndarray:
        """Slip coordinates (m, 2) at ρ: damped Newton on the cone conditions from `guess`."""
        coordinates = np.where(self.mask, guess, 0.0)
        if len(self.slide) == 0:
            return coordinates
        load_factor = self.load_factor(rho)

        def evaluate(xi):
            positions, normals, derivatives, normal_derivatives = self.geometry(rho, xi)
            forces = self.forces(positions, load_factor)
            return forces, normals, derivatives, normal_derivatives, self._residual(forces, normals, derivatives)[self.mask]

        forces, normals, derivatives, normal_derivatives, residual = evaluate(coordinates)
        for _ in range(50):
            if np.max(np.abs(residual)) <= 1e-11:
                return coordinates
            jacobian, _, _ = self._jacobian(forces, normals, derivatives, normal_derivatives)
            try:
                step = np.linalg.solve(jacobian, -residual)
            except np.linalg.LinAlgError:
                break
            shrink = 1.0
            while True:
                trial = coordinates.copy()
                trial[self.mask] += shrink * step
                trial_values = evaluate(trial)
                if np.max(np.abs(trial_values[-1])) < np.max(np.abs(residual)) or shrink <= 1e-3:
                    break
                shrink *= 0.5
            coordinates = trial
            forces, normals, derivatives, normal_derivatives, residual = trial_values
            if np.max(np.abs(shrink * step)) < 1e-15:
                if np.max(np.abs(residual)) <= 1e-8:
                    return coordinates
                break
        worst = int(self.state.nodes[np.nonzero(self.mask)[0][int(np.argmax(np.abs(residual)))]])
        raise NonConvergenceError(
            f"slip equations did not converge at parameter {rho:.12g} (node {worst})", node=worst, event="slide"
        )

    def snapshot(self, rho: float, guess: np.ndarray) -> _Snapshot:
        coordinates = self.solve_sliding(rho, guess)
        load_factor = self.load_factor(rho)
        positions, normals, derivatives, normal_derivatives = self.geometry(rho, coordinates)
        forces = self.forces(positions, load_factor)
        position_rates = self.node_velocity.copy()
        coordinate_rates = np.zeros((self.m, 2))
        base_force_rates = (self.blocks.C @ position_rates.ravel() + self.load_rate * self.load_forces).reshape(-1, 3)
        if len(self.slide):
            jacobian, rows, weights = self._jacobian(forces, normals, derivatives, normal_derivatives)
            residual_rates = np.einsum("ei,ei->e", weights, base_force_rates[rows]) / self.force_scale
            coordinate_rates[self.mask] = np.linalg.solve(jacobian, -residual_rates)
            position_rates = position_rates + np.einsum("mj,mji->mi", coordinate_rates, derivatives)
        force_rates = (self.blocks.C @ position_rates.ravel() + self.load_rate * self.load_forces).reshape(-1, 3)
        return _Snapshot(
            rho, load_factor, coordinates, positions, forces, normals, coordinate_rates, position_rates, force_rates,
            derivatives[:, 0],
        )

    def alignment(self, snap: _Snapshot) -> np.ndarray:
        """cos(angle between −f_t and the slip direction) (p,) of the frictional sliders; 1 at zero force."""
        rows = self.frictional
        f_n = np.einsum("ij,ij->i", snap.forces[rows], snap.normals[rows])
        tangential = snap.forces[rows] - f_n[:, None] * snap.normals[rows]
        size = np.linalg.norm(tangential, axis=1)
        direction = snap.slip_tangents[rows] / np.linalg.norm(snap.slip_tangents[rows], axis=1, keepdims=True)
        cosine = -np.einsum("ij,ij->i", tangential, direction) / np.maximum(size, 1e-300)
        negligible = size <= 1e-9 * self.force_scale
        if self.problem.realignment_floor > 0 and len(rows):
            normal_forces = np.einsum("ij,ij->i", snap.forces, snap.normals)
            bodies = self.state.body
            largest = np.array([normal_forces[bodies == bodies[t]].max() for t in rows])
            negligible |= size < self.problem.realignment_floor * largest
        return np.where(negligible, 1.0, cosine)

    def free_points(self, snap: _Snapshot) -> tuple[np.ndarray, np.ndarray]:
        """Positions (s, 3) of the free candidate nodes and their rates per unit ρ."""
        displacement = self.free_map @ (snap.positions - self.rest).ravel() + snap.load_factor * self.free_load
        rate = self.free_map @ snap.position_rates.ravel() + self.load_rate * self.free_load
        return self.free_rest + displacement.reshape(-1, 3), rate.reshape(-1, 3)

    # -- event functions, dimensionless, positive while the configuration is valid
    def event_labels(self) -> list[tuple[EventType, int, int]]:
        """(type, node id, body index) of each entry of `event_values`, in order (fixed per interval)."""
        if self._labels is None:
            labels: list[tuple[EventType, int, int]] = []
            nodes, bodies = self.state.nodes.tolist(), self.state.body.tolist()
            for t in range(self.m):
                labels.append(("B", nodes[t], bodies[t]))
                if self.state.slip_dofs[t] == 0:
                    labels.append(("C", nodes[t], bodies[t]))
            labels.extend(("D", nodes[t], bodies[t]) for t in self.frictional)
            labels.extend(("R", nodes[t], bodies[t]) for t in self.frictional)
            free = self.free.tolist()
            for k in range(len(self.problem.bodies)):
                labels.extend(("A", q, k) for q in free)
            self._labels = labels
        return self._labels

    def event_values(self, snap: _Snapshot) -> tuple[np.ndarray, list[tuple[EventType, int, int]]]:
        """B: f_n; C: μf_n − |f_t| (per force scale); D: slip rate (per size/length); R: cos misalignment
        over its bound; A: gap (per size). Positive while the configuration is valid."""
        f_n = np.einsum("ij,ij->i", snap.forces, snap.normals)
        tangential = np.linalg.norm(snap.forces - f_n[:, None] * snap.normals, axis=1)
        per_node = np.column_stack([f_n, self.mu * f_n - tangential]) / self.force_scale
        parts = [per_node[self._contact_mask]]
        speeds = np.array([self.shapes[t].slip_speed() for t in self.frictional])
        parts.append(snap.coordinate_rates[self.frictional, 0] * speeds * self.length / self.size)
        parts.append(self.alignment(snap) - self.cos_misalignment)
        if len(self.free):
            points, _ = self.free_points(snap)
            centers = self.centers(snap.rho)
            for k, body in enumerate(self.problem.bodies):
                parts.append(body.shape.gap(points - centers[k]) / self.size)
        return np.concatenate(parts), self.event_labels()

    def affine_roots(self, snap: _Snapshot, horizon: float) -> list[tuple[float, EventType, int, int]]:
        """Exact next roots (ρ, type, node, body) when every contact node sticks (affine forces and points)."""
        roots: list[tuple[float, EventType, int, int]] = []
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


def _cone_exit(mu: float, f_n: float, df_n: float, f_t: np.ndarray, df_t: np.ndarray) -> float | None:
    """First s > 0 with μ(f_n + s df_n) = |f_t + s df_t| and f_n + s df_n > 0, starting inside the cone."""
    a = mu * mu * df_n * df_n - df_t @ df_t
    b = 2.0 * (mu * mu * f_n * df_n - f_t @ df_t)
    c = mu * mu * f_n * f_n - f_t @ f_t
    if not (f_n > 0 and c > 0):
        return None
    if abs(a) <= 1e-14 * max(abs(b), abs(c), 1e-300):
        candidates = [-c / b] if b < 0 else []
    else:
        discriminant = b * b - 4.0 * a * c
        if discriminant < 0:
            return None
        root = np.sqrt(discriminant)
        q = -0.5 * (b + np.copysign(root, b))
        candidates = [q / a, c / q] if q != 0 else [-b / (2 * a)]
    valid = [s for s in candidates if s > 0 and f_n + s * df_n > 0]
    return min(valid) if valid else None


# --------------------------------------------------------------------------- the engine


def advance_solid(
    problem: SolidProblem,
    state: SolidState,
    length: float,
    velocities: np.ndarray,
    *,
    load_rate: float = 0.0,
    step_fraction: float = 0.02,
    tie_fraction: float = 1e-9,
    stop: Callable[[SolidState], str | None] | None = None,
    max_events: int = 5000,
    progress: Callable[[float], None] | None = None,
    max_misalignment_deg: float = DEFAULT_MISALIGNMENT_DEG,
) -> SolidAdvance:
    """Move the bodies by velocities·ρ (and the load factor by load_rate·ρ) for ρ over [ρ₀, ρ₀ + length].

    velocities: (b, 3) metres per unit ρ. stop: called after every event time; a returned string
    ends the run with that reason. progress: called with the fraction of `length` done after every
    interval (it may raise to cancel). A contact set that stops fixing the rigid motions ends the
    run with stopped = "underconstrained: ...".
    """
    velocities = np.asarray(velocities, dtype=float)
    if velocities.shape != (len(problem.bodies), 3) or not np.all(np.isfinite(velocities)):
        raise ValueError(f"velocities must be finite with shape ({len(problem.bodies)}, 3), got {velocities.shape}")
    if not (np.isfinite(length) and length >= 0):
        raise ValueError(f"length must be finite and >= 0, got {length}")
    if not 0 < step_fraction <= 1:
        raise ValueError(f"step_fraction must be in (0, 1], got {step_fraction}")
    if not np.isfinite(load_rate):
        raise ValueError(f"load_rate must be finite, got {load_rate}")
    with threadpool_limits(limits=1, user_api="blas"):
        cos_bound = float(np.cos(np.radians(max_misalignment_deg)))
        return _advance(
            problem, state, length, velocities, load_rate, step_fraction, tie_fraction, stop, max_events, progress, cos_bound
        )


def _advance(problem, state, length, velocities, load_rate, step_fraction, tie_fraction, stop, max_events, progress, cos_bound):
    start_parameter = state.parameter
    end = start_parameter + length
    tolerance = 1e-12 * max(length, 1e-300)
    tie = tie_fraction * max(length, 1e-300)
    events: list[ContactEvent3D] = []
    frames = [state]
    frame_events: list[tuple[int, ...]] = [()]
    stopped = None
    framed = 0

    def record(current: SolidState) -> None:
        nonlocal framed
        frames.append(current)
        frame_events.append(tuple(range(framed, len(events))))
        framed = len(events)

    try:
        state, cascade = _settle(problem, state, velocities, load_rate, length, cos_bound)
        events.extend(cascade)
        if cascade:
            record(state)
        while state.parameter < end - tolerance and length > 0:
            interval = _make_interval(problem, state, velocities, load_rate, length, cos_bound)
            hit, final = _next_event(interval, end, step_fraction * length, tie, tolerance)
            state = _state_at(interval, final)
            if progress is not None:
                progress((state.parameter - start_parameter) / length)
            if hit is None:
                break
            events.extend(ContactEvent3D(kind, problem.bodies[body].name, node, final.rho) for kind, node, body in hit)
            state = _apply(problem, interval, state, final, hit)
            state, cascade = _settle(problem, state, velocities, load_rate, length, cos_bound)
            events.extend(cascade)
            record(state)
            if len(events) > max_events:
                last = events[-1]
                raise NonConvergenceError(
                    f"more than {max_events} events (last: {last.type} at node {last.node}, parameter {last.parameter:.12g})",
                    node=last.node,
                    event=last.type,
                )
            if stop is not None and (reason := stop(state)) is not None:
                stopped = reason
                break
    except AdvanceStopped as reason:
        stopped = str(reason)
    except _Underconstrained as error:
        stopped = f"underconstrained: {error}"
    if frames[-1] is not state or framed < len(events):
        record(state)
    return SolidAdvance(state, tuple(events), tuple(frames), tuple(frame_events), stopped)


def _make_interval(problem, state, velocities, load_rate, length, cos_bound) -> _Interval:
    interval = _Interval(problem, state, velocities, load_rate)
    rate_scale = np.abs(interval.blocks.C).max() * np.abs(velocities).max() * length
    load_scale = np.abs(interval.load_forces).max() * max(abs(load_rate) * length, state.load_factor)
    current = np.abs(state.forces).max() if len(state.forces) else 0.0
    interval.force_scale = max(current, rate_scale, load_scale, 1e-300)
    interval.length = length
    interval.cos_misalignment = cos_bound
    return interval


def _next_event(interval: _Interval, end: float, step: float, tie: float, tolerance: float):
    """Locate the first event in (ρ_l, end]; return (events or None, snapshot there)."""
    rho0 = interval.state.parameter
    start = interval.snapshot(rho0, np.zeros((interval.m, 2)))
    if len(interval.slide) == 0:
        roots = [r for r in interval.affine_roots(start, end - rho0) if r[0] > rho0 + tolerance]
        hit, rho_hit = _earliest(roots, tie)
        final = interval.snapshot(rho_hit if hit else end, start.coordinates)
        return hit, final
    values0, labels = interval.event_values(start)
    armed = values0 > 1e-9
    previous, rho = start, rho0
    while rho < end - tolerance:
        rho_next = rho + step if rho + step < end - tolerance else end
        guess = previous.coordinates + previous.coordinate_rates * (rho_next - rho)
        failure = None
        try:
            current = interval.snapshot(rho_next, guess)
        except NonConvergenceError as error:
            failure = error
            current = _last_solvable(interval, previous, rho_next, tolerance)
        values, _ = interval.event_values(current)
        crossed = np.flatnonzero(armed & (values <= 0))
        if failure is not None and not len(crossed):
            # The slip system has no solution beyond ρ_c: a sliding node's force has reached the
            # cone's apex (f = 0), i.e. its contact breaks there (event B at the domain boundary).
            f_n = np.einsum("ij,ij->i", current.forces, current.normals) / interval.force_scale
            apex = [t for t in interval.slide if f_n[t] <= 1e-7]
            if not apex:
                raise failure
            nodes, bodies = interval.state.nodes, interval.state.body
            return [("B", int(nodes[t]), int(bodies[t])) for t in apex], current
        if len(crossed):
            return _first_crossing(interval, previous, current, crossed, values0, tie, tolerance)
        armed |= values > 1e-9
        previous, rho = current, rho_next
    return None, previous


def _first_crossing(interval, left: _Snapshot, right: _Snapshot, crossed: np.ndarray, values0, tie: float, tolerance: float):
    """The earliest root among the event functions that changed sign on [left, right], and its ties.

    Brent on the function whose linearly interpolated crossing is first; any other crossed
    function already ≤ 0 there crosses earlier and is refined instead, until none does. Functions
    ≤ 0 at the root plus `tie` are processed with it.
    """
    left_values, labels = interval.event_values(left)
    right_values, _ = interval.event_values(right)
    span = right.rho - left.rho
    with np.errstate(divide="ignore", invalid="ignore"):
        estimates = left.rho + span * left_values[crossed] / (left_values[crossed] - right_values[crossed])
    order = crossed[np.argsort(estimates)]
    index, hi = int(order[0]), right.rho
    while True:
        rho_hit = _root(_event_function(interval, left, index), left.rho, hi, tolerance)
        at_hit = interval.snapshot(rho_hit, left.coordinates + left.coordinate_rates * (rho_hit - left.rho))
        values, _ = interval.event_values(at_hit)
        earlier = [int(i) for i in order if i != index and values[i] < 0 and rho_hit > left.rho + tolerance]
        if not earlier:
            break
        index, hi = earlier[0], rho_hit
    after = min(rho_hit + tie, hi)
    tied_values = interval.event_values(
        interval.snapshot(after, left.coordinates + left.coordinate_rates * (after - left.rho))
    )[0] if after > rho_hit else values
    together = {labels[index]} | {labels[int(i)] for i in order if tied_values[i] <= 0 or values[i] <= 0}
    hit = sorted(together, key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]))
    return hit, at_hit


def _last_solvable(interval: _Interval, left: _Snapshot, right: float, tolerance: float) -> _Snapshot:
    """Bisect (left.ρ, right) for the last ρ where the slip system still solves; its snapshot."""
    good, lo, hi = left, left.rho, right
    while hi - lo > tolerance:
        middle = 0.5 * (lo + hi)
        try:
            good = interval.snapshot(middle, good.coordinates + good.coordinate_rates * (middle - good.rho))
            lo = middle
        except NonConvergenceError:
            hi = middle
    return good


def _root(function: Callable[[float], float], a: float, b: float, tolerance: float) -> float:
    """Brent's root in [a, b] of an event function positive at a and ≤ 0 at b (as sampled).

    Re-solving at b from another guess can move a value sampled at the round-off level to the
    other side of zero; the crossing is then at b itself.
    """
    if function(b) > 0:
        return b
    return brentq(function, a, b, xtol=tolerance, rtol=4 * np.finfo(float).eps)


def _event_function(interval: _Interval, left: _Snapshot, index: int) -> Callable[[float], float]:
    def value(rho: float) -> float:
        guess = left.coordinates + left.coordinate_rates * (rho - left.rho)
        return float(interval.event_values(interval.snapshot(rho, guess))[0][index])

    return value


def _earliest(roots, tie: float):
    if not roots:
        return None, None
    first = min(root[0] for root in roots)
    together = sorted(
        {(kind, node, body) for rho, kind, node, body in roots if rho <= first + tie},
        key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]),
    )
    return together, first


def _state_at(interval: _Interval, snap: _Snapshot) -> SolidState:
    state = interval.state
    centers = interval.centers(snap.rho)
    red = interval.problem.reduction
    delta = (snap.positions - interval.rest).ravel()
    forces = snap.forces.ravel()
    modes = interval.blocks.E.T @ delta + snap.load_factor * interval.load_modes
    field = red.apply_flexibility(interval.dofs, forces) + snap.load_factor * interval.deflection + red.rigid_modes @ modes
    # Sliding nodes restart their slip coordinates from here, keeping their fixed directions.
    return replace(
        state,
        parameter=snap.rho,
        load_factor=snap.load_factor,
        centers=centers,
        relative=snap.positions - centers[state.body],
        forces=snap.forces,
        displacements=field.reshape(-1, 3),
    )


def _apply(problem: SolidProblem, interval: _Interval, state: SolidState, snap: _Snapshot, hit) -> SolidState:
    """Make the transitions of simultaneous events; the field is continuous across them."""
    nodes, body = list(state.nodes), list(state.body)
    dofs, basis, relative = list(state.slip_dofs), list(state.slip_basis), list(state.relative)
    forces = list(state.forces)
    remove = set()
    for kind, node, k in hit:
        if kind == "A":
            continue
        t = nodes.index(node)
        if kind == "B":
            remove.add(t)
        elif kind in ("C", "R"):
            normal = snap.normals[t]
            tangential = snap.forces[t] - (snap.forces[t] @ normal) * normal
            if np.linalg.norm(tangential) <= 1e-9 * interval.force_scale:
                rate = snap.force_rates[t]
                tangential = rate - (rate @ normal) * normal
            shape = problem.bodies[k].shape
            basis[t] = shape.slip_basis(state.relative[t], tangential, problem.bodies[k].mu == 0.0)
            dofs[t] = 2 if problem.bodies[k].mu == 0.0 else 1
        elif kind == "D":
            dofs[t] = 0
            basis[t] = np.zeros((2, 3))
    for kind, node, k in hit:
        if kind == "A":
            shape = problem.bodies[k].shape
            point = shape.project(problem.rest[node] + state.displacements[node] - state.centers[k])
            frictionless = problem.bodies[k].mu == 0.0
            nodes.append(node)
            body.append(k)
            dofs.append(2 if frictionless else 0)
            basis.append(shape.slip_basis(point, np.zeros(3), True) if frictionless else np.zeros((2, 3)))
            relative.append(point)
            forces.append(np.zeros(3))
    keep = [t for t in range(len(nodes)) if t not in remove]
    return _recompute(
        problem,
        interval.force_scale,
        replace(
            state,
            nodes=np.array([nodes[t] for t in keep], dtype=np.int64),
            body=np.array([body[t] for t in keep], dtype=np.int64),
            slip_dofs=np.array([dofs[t] for t in keep], dtype=np.int64),
            slip_basis=np.array([basis[t] for t in keep]).reshape(-1, 2, 3),
            relative=np.array([relative[t] for t in keep]).reshape(-1, 3),
            forces=np.array([forces[t] for t in keep]).reshape(-1, 3),
        ),
    )


def _recompute(problem: SolidProblem, force_scale: float, state: SolidState) -> SolidState:
    """Forces and field of a state whose contact configuration just changed (same ρ, same positions)."""
    try:
        interval = _Interval(problem, state, np.zeros_like(state.centers), 0.0)
    except _Underconstrained:
        return state
    load_scale = np.abs(interval.load_forces).max() * state.load_factor
    interval.force_scale = max(force_scale, load_scale, 1e-300)
    snap = interval.snapshot(state.parameter, np.zeros((interval.m, 2)))
    return _state_at(interval, snap)


def _settle(problem, state, velocities, load_rate, length, cos_bound, max_rounds: int | None = None):
    """Cascade the zero-length transitions a new configuration needs at once; returns (state, events)."""
    events: list[ContactEvent3D] = []
    rounds = max_rounds or 4 * (len(state.nodes) + 5)
    seen: dict[tuple[str, int], int] = {}
    for _ in range(rounds):
        interval = _make_interval(problem, state, velocities, load_rate, length, cos_bound)
        snap = interval.snapshot(state.parameter, np.zeros((interval.m, 2)))
        hit = _immediate(interval, snap, frozenset(node for kind, node in seen if kind == "B"))
        if not hit:
            return state, events
        for kind, node, body in hit:
            key = (kind, node)
            seen[key] = seen.get(key, 0) + 1
            if seen[key] > 2:
                raise NonConvergenceError(
                    f"event {kind} at node {node} repeats without progress at parameter {state.parameter:.12g}",
                    node=node,
                    event=kind,
                )
            events.append(ContactEvent3D(kind, problem.bodies[body].name, node, state.parameter))
        state = _apply(problem, interval, state, snap, hit)
    raise NonConvergenceError(f"zero-length events do not settle at parameter {state.parameter:.12g}")


def _immediate(interval: _Interval, snap: _Snapshot, released: frozenset = frozenset()):
    """Transitions inconsistent from the start: value at its limit and moving the wrong way.

    released: nodes released (B) earlier in this cascade; such a node that came back (A) and would
    pull while sticking slides instead (C): neither free nor sticking is consistent for it.
    """
    scale = interval.force_scale
    hit = []
    for t in range(interval.m):
        node, body = int(interval.state.nodes[t]), int(interval.state.body[t])
        normal = snap.normals[t]
        f_n, df_n = snap.forces[t] @ normal, snap.force_rates[t] @ normal
        sticking = interval.state.slip_dofs[t] == 0
        if f_n <= 1e-9 * scale and (df_n < 0 or f_n < -1e-9 * scale):
            if sticking and node in released and interval.mu[t] > 0 and abs(f_n) <= 1e-9 * scale:
                hit.append(("C", node, body))
            else:
                hit.append(("B", node, body))
            continue
        if sticking:
            tangential = snap.forces[t] - f_n * normal
            tangential_rate = snap.force_rates[t] - df_n * normal
            size = np.linalg.norm(tangential)
            g = interval.mu[t] * f_n - size
            if size > 1e-12 * scale:
                dg = interval.mu[t] * df_n - tangential @ tangential_rate / size
            else:
                dg = interval.mu[t] * df_n - np.linalg.norm(tangential_rate)
            if g < -1e-9 * scale or (g <= 1e-9 * scale and dg < 0):
                hit.append(("C", node, body))
    for t, cosine in zip(interval.frictional, interval.alignment(snap)):
        if snap.coordinate_rates[t, 0] < 0:
            hit.append(("D", int(interval.state.nodes[t]), int(interval.state.body[t])))
        elif cosine < interval.cos_misalignment - 1e-12:
            hit.append(("R", int(interval.state.nodes[t]), int(interval.state.body[t])))
    if len(interval.free):
        points, rates = interval.free_points(snap)
        centers = interval.centers(snap.rho)
        for k, body in enumerate(interval.problem.bodies):
            relative = points - centers[k]
            gap = body.shape.gap(relative)
            gap_rate = body.shape.gap_rate(relative, rates - interval.velocities[k])
            touching = np.flatnonzero((gap <= 1e-9 * interval.size) & (gap_rate < 0))
            hit.extend(("A", int(interval.free[q]), k) for q in touching)
    return sorted(hit, key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]))
