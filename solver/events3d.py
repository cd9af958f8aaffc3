"""Event-driven quasi-static frictional contact of a solid under gravity (thesis §5.4.1–5.4.2).

The 3D counterpart of `solver.events` (same structure: intervals of fixed contact configuration,
events located exactly, zero-length cascades settled at once). Rigid bodies — hemispherical
fingertips and the table plane (`solver.tips3d`) — translate with velocities per unit parameter
ρ, and the gravity load L may be ramped with it (load factor λ(ρ) = λ₀ + λ′(ρ − ρ₀)), which is how
the resting configuration is found. Contact forces (5.10) are

    f̄ = C(δ̄ − λD̄) − λ E QᵀL = C δ̄ + λ f̄_g,

the field (5.6) Δ = K⁺[:, c] f̄ + λD + Q b with b = Eᵀ δ̄ + λ b_g (see `solver.reduced`).

Each contact node sticks (moves with its body) or slides on the body's surface, two slip
coordinates per node (metres along the surface's tangents at the start of an interval; on a
fingertip mapped onto the sphere by the gnomonic projection of `solver.tips3d`). A frictionless
slider carries no tangential force (f·∂q/∂ξ = 0). A frictional slider obeys the circular Coulomb
cone exactly: its force is on the cone, |f⊥| = μ f·n̂ (the norm form of 5.11 and 5.13), and its
friction opposes its slip, f⊥ = −μ f_n ŝ, with the slip direction ŝ an unknown: the sliders are
advanced in steps of `step_fraction`·length (and to every event), each step solved implicitly
(backward Euler, as a return mapping: the step's tangential displacement runs opposite the
tangential force at its end) by Newton with the analytic Jacobian of `_Interval.slip_system`.
Between steps, and for the event functions' ρ-derivatives, the rates come from the same system
linearised at the step's end.

Events: **A** a free surface node reaches a body; **B** a contact node's normal force reaches zero;
**C** a sticking node's force reaches its cone; **D** a sliding node's slip rate reaches zero.
With every node sticking, forces and free-node positions are affine in ρ: B and table A have linear
roots, C (|f_t|² = μ²f_n², a quadratic) and tip A (a sphere) closed-form quadratic roots. With
sliding nodes the event functions are bracketed on the steps and refined by Newton on their
analytic ρ-derivatives (kept inside the bracket; Brent for D, whose derivative needs ξ̈).

Ties closer than `tie_fraction`·length are processed together in the order (type, body,
node). A new configuration is settled at once (zero-length cascades): contact changes (B, A)
first, then, when nodes on their friction cones are involved, their stick/slip modes are chosen
together as the solution of the rate problem's linear complementarity problem (Lemke's method,
`solver.complementarity`) instead of flipping them one at a time, which can cycle. A contact set
that no longer fixes the rigid motions (fewer than three non-collinear nodes, Theorem 5.3.1) ends
the run with `stopped` = "underconstrained ...".

Cost (docs/benchmarks/pickup.md): the blocks of a contact set are updated from the previous
set's (`ContactReduction.blocks`); free nodes move by K⁺ f̄ + λD + Q b, evaluated for the nodes
within `WATCH_MARGIN` of a body inside an interval and for every candidate once per event time
(an interval that missed one is redone with it watched); the (n, 3) field of a state is deferred
(`DeferredField`) and the frames' fields are evaluated together at the end of a run.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Callable, Literal, Sequence

import numpy as np
from scipy.optimize import brentq
from threadpoolctl import threadpool_limits

from solver.complementarity import ComplementarityError, solve_lcp
from solver.events import AdvanceStopped, ContactInvariantError, NonConvergenceError, check_event_count
from solver.reduced import ContactBlocks, ContactReduction
from solver.tips3d import ContactShape

log = logging.getLogger(__name__)

EventType = Literal["A", "B", "C", "D"]
EVENT_ORDER = {"A": 0, "B": 1, "C": 2, "D": 3}
SLIP_TOLERANCE = 1e-13
"""The slip equations are solved to this residual: forces per the interval's force scale (the cone
to 1e-13 of it), displacements per the solid's size."""
MAX_SLIP_STEP = 10.0
"""A Newton step of the slip equations larger than this (slip coordinates in metres, γ per solid size,
direction components, which change by up to 2 when a direction reverses) has left the solution's
neighbourhood: the iteration stops there."""
SLIP_ACCEPT = 1e-9
"""Where Newton stalls short of SLIP_TOLERANCE (the system is ill-conditioned next to the cone's apex,
a slider whose force vanishes), the best iterate is accepted if its residual is below this."""
RATE_TOLERANCE = 1e-9
"""A rate decides a transition at an instant (release, slip reversal, a node reaching a body, a
node leaving its cone) only when its change over the whole phase exceeds this fraction of its scale
(the force scale, the solid's size): rates that are zero but for round-off decide nothing, so
that the outcome does not depend on the BLAS thread count."""
APEX_FRACTION = 1e-9
"""A frictional slider with μ f_n at most this fraction of the force scale is at the cone's apex."""
APEX_STEP = 1e-4
"""The step (fraction of the phase's length) whose difference gives the rates when a slider is at the apex."""
WATCH_MARGIN = 0.02
"""Free candidates within this fraction of the solid's size of a body are watched for event A inside
an interval; all are checked at every event time, and an interval that missed one is redone."""
WATCH_ALL = 500
"""Up to this many candidates every one is watched (evaluating them all at each sample is cheap)."""
ARM_LEVEL = 1e-9
"""An event function (per its scale) above this at an interval's start is located where it reaches
zero. One within it (a node that has just joined a body, a slider that has just started: zero but
for round-off) was found consistent by its rates at the start (`_immediate`); it is located where it
falls this far below its start value (or below zero), which the frame check's tolerances cover: a
function at zero with a zero rate can still turn negative at second order."""
MAX_REPEATS = 8
"""Times one transition (type, node) may recur in a zero-length cascade before NonConvergenceError."""

__all__ = [
    "AdvanceStopped",
    "ContactInvariantError",
    "check_frame",
    "Body",
    "ContactSolution",
    "ContactEvent3D",
    "HeldContacts",
    "DeferredField",
    "NonConvergenceError",
    "SolidAdvance",
    "SolidProblem",
    "SolidState",
    "advance_solid",
    "contact_solution",
    "evaluate_fields",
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
    """

    reduction: ContactReduction
    candidates: np.ndarray
    bodies: tuple[Body, ...]
    load: np.ndarray

    @property
    def rest(self) -> np.ndarray:
        return self.reduction.nodes


@dataclass(frozen=True, eq=False)
class DeferredField:
    """The displacement field Δ = K⁺[:, c] f̄ + λD + Q b of a state (5.6), not yet evaluated.

    dofs: (3m,) contact DOFs; forces: (3m,) N; modes: (r,) rigid-mode coefficients b; load_factor: λ.
    """

    reduction: ContactReduction
    dofs: np.ndarray
    forces: np.ndarray
    modes: np.ndarray
    load_factor: float
    deflection: np.ndarray

    def evaluate(self) -> np.ndarray:
        return evaluate_fields([self])[0]


def evaluate_fields(fields: Sequence[DeferredField]) -> list[np.ndarray]:
    """Evaluate deferred fields over one reduction together (blocked products with the cached columns), (n, 3) each."""
    if not fields:
        return []
    red = fields[0].reduction
    compliant = red.apply_flexibility_batch([f.dofs for f in fields], [f.forces for f in fields])
    modes = red.rigid_modes @ np.column_stack([f.modes for f in fields])
    out = []
    for k, f in enumerate(fields):
        array = (compliant[:, k] + f.load_factor * f.deflection + modes[:, k]).reshape(-1, 3)
        array.setflags(write=False)
        out.append(array)
    return out


def _evaluate_states(states: Sequence[SolidState], batch: int = 64) -> None:
    """Evaluate the deferred fields of `states` in blocks of `batch` (bounded temporary memory)."""
    pending = [s for s in dict.fromkeys(states) if isinstance(s.displacement_field, DeferredField)]
    for start in range(0, len(pending), batch):
        group = pending[start : start + batch]
        for state, array in zip(group, evaluate_fields([s.displacement_field for s in group])):
            object.__setattr__(state, "displacement_field", array)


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
    centers: np.ndarray
    nodes: np.ndarray
    body: np.ndarray
    slip_dofs: np.ndarray
    slip_basis: np.ndarray
    relative: np.ndarray
    forces: np.ndarray
    displacement_field: np.ndarray | DeferredField
    slip_velocities: np.ndarray | None = None

    @property
    def displacements(self) -> np.ndarray:
        """(n, 3) nodal displacement field, metres."""
        field = self.displacement_field
        if isinstance(field, DeferredField):
            field = field.evaluate()
            object.__setattr__(self, "displacement_field", field)
        return field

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
        slip_basis[t] = problem.bodies[body[t]].shape.tangent_basis(relative[t][None])[0]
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
        displacement_field=field,
    )
    return _recompute(problem, 1.0, state)


def slip_opposition(problem: SolidProblem, state: SolidState) -> np.ndarray:
    """For each frictionally sliding node, cos of the angle between its tangential force and −(its slip velocity).

    1 means the friction force exactly opposes the slip (maximum dissipation). A slider whose
    tangential force vanishes (at most 1e-9 of the largest force, as at a B event) or whose slip
    velocity does (at most 1e-9 metres per unit parameter, as at a D event or while the whole
    solid is carried) counts as 1. Returns (p,) in node order.
    """
    rows = np.flatnonzero(state.slip_dofs == 1)
    if state.slip_velocities is None:
        raise ValueError("state: its slip velocities were not computed (a state the engine made at an event has them)")
    forces, velocities = state.forces[rows], state.slip_velocities[rows]
    normals = np.array([problem.bodies[state.body[t]].shape.normal(state.relative[t][None])[0] for t in rows]).reshape(-1, 3)
    tangential = forces - np.einsum("ij,ij->i", forces, normals)[:, None] * normals
    size, speed = np.linalg.norm(tangential, axis=1), np.linalg.norm(velocities, axis=1)
    negligible = (size <= 1e-9 * (np.abs(state.forces).max() if len(state.forces) else 0.0)) | (speed <= 1e-9)
    cosine = -np.einsum("ij,ij->i", tangential, velocities) / np.maximum(size * speed, 1e-300)
    return np.where(negligible, 1.0, cosine)


@dataclass(frozen=True, eq=False)
class ContactSolution:
    """Forces and field with every contact node held where it is (5.6, 5.10).

    forces, normals: (m, 3) per contact node, N and unit; free_nodes: (s,) candidate nodes not in
    contact and free_points: (s, 3) their positions, m; displacements: (n, 3), m (None if not asked for).
    """

    forces: np.ndarray
    normals: np.ndarray
    free_nodes: np.ndarray
    free_points: np.ndarray
    displacements: np.ndarray | None


def contact_solution(problem: SolidProblem, state: SolidState) -> ContactSolution:
    """Solve with the state's contact nodes fixed at their current positions under its load factor.

    Raises ValueError when the contact set does not fix the rigid motions (Theorem 5.3.1).
    """
    held = HeldContacts(problem, state)
    free, points = held.free_points()
    return ContactSolution(held.forces, held.normals, free, points, held.displacements())


class HeldContacts:
    """The state's contact nodes held where they are under its load factor (5.6, 5.10; the system of
    the lift test, §5.4.3), solved once; then nodes can be released one by one.

    With x = (f̄, b) = M⁻¹ r the solution for the base set, releasing the nodes R (their forces
    become zero, the others keep their displacements) gives x' = x_K − M⁻¹_KR (M⁻¹_RR)⁻¹ x_R: the
    inverse of M without R's rows and columns is the Schur complement of M⁻¹_RR in M⁻¹, so each
    release costs O(m·r) instead of a new reduction. Raises ValueError when the contact set does
    not fix the rigid motions (Theorem 5.3.1).
    """

    def __init__(self, problem: SolidProblem, state: SolidState) -> None:
        m = len(state.nodes)
        held = replace(state, slip_dofs=np.zeros(m, dtype=np.int64), slip_basis=np.zeros((m, 2, 3)))
        try:
            configuration = _configuration(problem, state.nodes, np.zeros(0, dtype=np.int64))
        except _Underconstrained as error:
            raise ValueError(str(error)) from None
        self.state = state
        self.interval = _Interval(problem, held, np.zeros_like(state.centers), 0.0, configuration)
        self.snap = self.interval.snapshot(state.parameter)
        blocks = configuration.blocks
        self._inverse = np.block([[blocks.C, blocks.E], [blocks.E.T, blocks.H]])
        self._base = np.concatenate([self.snap.forces.ravel(), self.snap.modes])
        self._solution = self._base
        self.active = np.ones(m, dtype=bool)

    @property
    def nodes(self) -> np.ndarray:
        return self.state.nodes[self.active]

    @property
    def forces(self) -> np.ndarray:
        """(a, 3) forces on the held (not released) nodes, N."""
        return self._solution[: 3 * len(self.active)].reshape(-1, 3)[self.active]

    @property
    def normals(self) -> np.ndarray:
        return self.snap.normals[self.active]

    @property
    def relative(self) -> np.ndarray:
        return self.state.relative[self.active]

    def release(self, node: int) -> None:
        """Let contact node `node` go (its force becomes zero; the others stay where they are)."""
        t = int(np.flatnonzero(self.state.nodes == node)[0])
        self.active[t] = False
        rigid = self.interval.problem.reduction.rigid_modes[(3 * self.nodes[:, None] + np.arange(3)).ravel()]
        singular = np.linalg.svd(rigid, compute_uv=False)
        if len(self.nodes) < 3 or singular[-1] <= 1e-10 * singular[0]:
            raise ValueError("contact_nodes: the contact set does not fix the rigid motions (Theorem 5.3.1)")
        released = (3 * np.flatnonzero(~self.active)[:, None] + np.arange(3)).ravel()
        holding = np.ones(len(self._base), dtype=bool)
        holding[released] = False
        kept = np.flatnonzero(holding)
        correction = self._inverse[np.ix_(kept, released)] @ np.linalg.solve(
            self._inverse[np.ix_(released, released)], self._base[released]
        )
        solution = np.zeros_like(self._base)
        solution[kept] = self._base[kept] - correction
        self._solution = solution

    def free_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Every free candidate (s,) — the released nodes included — and its position (s, 3), m, by one
        product with the candidate rows of K⁺."""
        return _candidate_points(self.interval, self._current_snapshot(), self.nodes)

    def displacements(self) -> np.ndarray:
        """(n, 3) displacement field, m."""
        return _state_at(self.interval, self._current_snapshot()).displacements

    def _current_snapshot(self) -> _Snapshot:
        """The base snapshot with the current forces (released nodes at zero) and rigid-mode coefficients."""
        if self.active.all():
            return self.snap
        m = len(self.active)
        return replace(self.snap, forces=self._solution[: 3 * m].reshape(-1, 3), modes=self._solution[3 * m :])


# --------------------------------------------------------------------------- one interval


@dataclass(frozen=True, eq=False)
class _Configuration:
    """What depends only on the ordered contact node set, shared by every interval with that set.

    blocks: C, E, H of (5.8)–(5.9); dofs: (3m,) contact DOFs; load_forces (3m,) N and load_modes
    (r,): the forces −(C D̄ + E QᵀL) and rigid-mode coefficients −(Eᵀ D̄ + H QᵀL) per unit load
    factor; deflection: D = K⁺L (3n,), m. free: (s,) candidate nodes not in contact, with the rows
    at their DOFs of K⁺[:, dofs] (3s, 3m) m/N, of Q (3s, r) and of D (3s,), and their rest
    positions (s, 3): a free node moves by K⁺ f̄ + λD + Q b (5.6), never through an (s, m) stiffness.
    """

    blocks: ContactBlocks
    dofs: np.ndarray
    load_forces: np.ndarray
    load_modes: np.ndarray
    deflection: np.ndarray
    free: np.ndarray
    free_flexibility: np.ndarray
    free_modes: np.ndarray
    free_deflection: np.ndarray
    free_rest: np.ndarray


def _configuration(problem: SolidProblem, nodes: np.ndarray, watch: np.ndarray | None = None) -> _Configuration:
    """The configuration of contact `nodes`; A events are looked for among `watch` (default: every candidate)."""
    red: ContactReduction = problem.reduction
    try:
        blocks = red.blocks(nodes)
    except ValueError as error:
        raise _Underconstrained(str(error)) from None
    dofs = red.contact_dofs(nodes)
    deflection = red.load_deflection(problem.load)
    rigid_load = red.rigid_modes.T @ problem.load
    free = np.setdiff1d(problem.candidates if watch is None else watch, nodes)
    free_dofs = (3 * free[:, None] + np.arange(3)).ravel()
    return _Configuration(
        blocks=blocks,
        dofs=dofs,
        load_forces=-(blocks.C @ deflection[dofs] + blocks.E @ rigid_load),
        load_modes=-(blocks.E.T @ deflection[dofs] + blocks.H @ rigid_load),
        deflection=deflection,
        free=free,
        free_flexibility=red.flexibility_block(free_dofs, dofs),
        free_modes=red.rigid_modes[free_dofs],
        free_deflection=deflection[free_dofs],
        free_rest=problem.rest[free],
    )


class _Configurations:
    """The last few `_Configuration`s of one engine run, by contact node order and watched nodes (C and D keep both)."""

    def __init__(self, problem: SolidProblem, size: int = 4) -> None:
        self.problem = problem
        self.size = size
        self._recent: dict[bytes, _Configuration] = {}

    def get(self, nodes: np.ndarray, watch: np.ndarray) -> _Configuration:
        key = np.asarray(nodes, dtype=np.int64).tobytes() + b"|" + np.asarray(watch, dtype=np.int64).tobytes()
        found = self._recent.pop(key, None)
        if found is None:
            found = _configuration(self.problem, nodes, watch)
            if len(self._recent) >= self.size:
                self._recent.pop(next(iter(self._recent)))
        self._recent[key] = found
        return found


@dataclass(frozen=True, eq=False)
class _Snapshot:
    """Everything at one ρ inside an interval (fixed contact configuration)."""

    rho: float
    load_factor: float
    coordinates: np.ndarray  # (m, 2) slip coordinates ξ from the interval's start (zero for sticking nodes), m
    positions: np.ndarray  # (m, 3)
    forces: np.ndarray  # (m, 3)
    normals: np.ndarray  # (m, 3)
    coordinate_rates: np.ndarray  # (m, 2) dξ/dρ
    slip_rates: np.ndarray  # (m,) dγ/dρ of frictional sliders: slip speed over the solid's size (zero otherwise)
    directions: np.ndarray  # (m, 3) unit slip directions ŝ of frictional sliders (zero otherwise)
    position_rates: np.ndarray  # (m, 3)
    force_rates: np.ndarray  # (m, 3)
    normal_rates: np.ndarray  # (m, 3) dn̂/dρ (non-zero for nodes sliding on a tip)
    modes: np.ndarray  # (r,) rigid-mode coefficients b of the field, Eᵀδ̄ + λ b_L
    slips: np.ndarray  # (m,) γ of the frictional sliders' step from the snapshot's base (zero otherwise)


class _Interval:
    """The fixed contact configuration between two events, evaluated at any ρ."""

    def __init__(
        self,
        problem: SolidProblem,
        state: SolidState,
        velocities: np.ndarray,
        load_rate: float,
        configuration: _Configuration | None = None,
    ) -> None:
        self.problem = problem
        self.state = state
        self.velocities = np.asarray(velocities, dtype=float)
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
        self.layout = _slip_layout(len(self.slide), self.frictional_rows, np.flatnonzero(state.slip_dofs[self.slide] == 2))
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
        C = self.blocks.C
        p = len(self.slide)
        # C's (slider, slider) blocks as one matrix per column slider s: (p, 3p, 3), rows (t, i), columns k.
        self.slide_stiffness = np.ascontiguousarray(
            C.reshape(m, 3, m, 3)[self.slide][:, :, self.slide, :].transpose(2, 0, 1, 3).reshape(p, 3 * p, 3)
        )
        self.base_force_rates = (C @ self.node_velocity.ravel() + self.load_rate * self.load_forces).reshape(-1, 3)
        self.force_scale = 1.0
        self.length = 1.0
        self._label_kinds: np.ndarray | None = None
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
            position, derivative, normal_derivative = shape.slide(self.state.relative[rows], self.state.slip_basis[rows], coordinates[rows])
            relative[rows] = position
            normals[rows] = shape.normal(position)
            derivatives[rows] = derivative
            normal_derivatives[rows] = normal_derivative
        return centers[self.state.body] + relative, normals, derivatives, normal_derivatives

    def forces(self, positions: np.ndarray, load_factor: float) -> np.ndarray:
        return (self.blocks.C @ (positions - self.rest).ravel() + load_factor * self.load_forces).reshape(-1, 3)

    # -- sliding nodes
    def slip_system(self, rho: float, coordinates: np.ndarray, slips: np.ndarray, directions: np.ndarray, base: np.ndarray):
        """The slip equations of a step from body-relative positions `base` (m, 3) to ρ: the geometry
        and forces at the unknowns x = (ξ of the p sliders, two each; then the slip γ and the unit
        slip direction ŝ (3) of the f frictional ones), the residual R, ∂R/∂x and ∂R/∂ρ (per force
        scale or per solid size).

        A frictionless slider: f·∂q/∂ξ = 0 (two rows). A frictional slider, the circular cone with
        the slip direction an unknown (the thesis' 5.11/5.13 with ŝ free): its friction opposes its
        slip with the full cone value, f⊥ + μ f_n ŝ = 0, and its step (body-relative, projected on
        the tangent plane P = I − n̂n̂ᵀ at its new position) runs along ŝ, PΔq/size − γŝ = 0 (two
        rows each, in the tangents B of its slip basis, which are independent on the tangent plane),
        with ŝ·n̂ = 0 and |ŝ| = 1: so |f⊥| = μ f_n and f⊥ = −μ f_n PΔq/|PΔq| (backward Euler of the
        slip rule, a return mapping; γ ≥ 0 is the slip over the size). Unlike |f⊥| = μ f_n alone
        these equations stay solvable through f = 0, where a slider's contact breaks (event B).
        """
        S, F, L = self.slide, self.force_scale, self.size
        p = len(S)
        positions, normals, T, dN = self.geometry(rho, coordinates)
        forces = self.forces(positions, self.load_factor(rho))
        values = (positions, normals, T, dN, forces)
        f, n, T, dN = forces[S], normals[S], T[S], dN[S]
        f_rate = self.base_force_rates[S]
        # ∂f_t/∂ξ_(s,c) = C_ts ∂q_s/∂ξ_c: (p, 3, p, 2), by one batched product over s
        dF = np.matmul(self.slide_stiffness, np.transpose(T, (0, 2, 1))).reshape(p, p, 3, 2).transpose(1, 2, 0, 3)
        fr = self.frictional_rows
        q = len(fr)
        size = 2 * p + 4 * q
        R = np.zeros(size)
        J = np.zeros((size, size))
        rate = np.zeros(size)
        xi = np.arange(2 * p).reshape(p, 2)  # columns of ξ
        # frictionless: f·∂q/∂ξ; its own term f·∂²q/∂ξ² = −(f·n̂)(∂q/∂ξ·∂n̂/∂ξ) once f is normal (zero on a plane)
        fl = np.flatnonzero(self.state.slip_dofs[S] == 2)
        if len(fl):
            rows = xi[fl].ravel()
            R[rows] = np.einsum("tai,ti->ta", T[fl], f[fl]).ravel() / F
            J[rows, : 2 * p] = np.einsum("tai,tisc->tasc", T[fl], dF[fl]).reshape(2 * len(fl), 2 * p) / F
            own = -np.einsum("ti,ti->t", f[fl], n[fl])[:, None, None] * np.einsum("tai,tci->tac", T[fl], dN[fl]) / F
            J[xi[fl][:, :, None], xi[fl][:, None, :]] += own
            rate[rows] = np.einsum("tai,ti->ta", T[fl], f_rate[fl]).ravel() / F
        if q:
            k = np.arange(q)
            t_rows = S[fr]
            f, n, T, dN, dF_t, f_rate = f[fr], n[fr], T[fr], dN[fr], dF[fr], f_rate[fr]
            B = self.state.slip_basis[t_rows]
            gamma, s = slips[t_rows], directions[t_rows]
            mu = self.mu[t_rows]
            T_c = np.transpose(T, (0, 2, 1))  # (q, 3, 2) ∂q/∂ξ_c
            dN_c = np.transpose(dN, (0, 2, 1))
            gamma_col = 2 * p + k
            s_cols = 2 * p + q + 3 * k[:, None] + np.arange(3)  # (q, 3)
            slip_rows = xi[fr]  # (q, 2): PΔq/size − γŝ
            friction_rows = 2 * p + 2 * k[:, None] + np.arange(2)  # (q, 2): f⊥ + μ f_n ŝ
            plane_row, unit_row = 2 * p + 2 * q + k, 2 * p + 3 * q + k
            f_n = np.einsum("ti,ti->t", f, n)
            tangential = f - f_n[:, None] * n
            step = positions[t_rows] - self.centers(rho)[self.state.body[t_rows]] - base[t_rows]
            along = np.einsum("ti,ti->t", step, n)
            R[slip_rows] = np.einsum("tai,ti->ta", B, (step - along[:, None] * n) / L - gamma[:, None] * s)
            R[friction_rows] = np.einsum("tai,ti->ta", B, tangential + mu[:, None] * f_n[:, None] * s) / F
            R[plane_row] = np.einsum("ti,ti->t", s, n)
            R[unit_row] = 0.5 * (np.einsum("ti,ti->t", s, s) - 1.0)
            # slip rows: ∂(PΔq)/∂ξ = P ∂q − (Δq·n̂) ∂n̂ − (Δq·∂n̂) n̂ on the node's own coordinates (∂q ⟂ n̂)
            d_step = T_c - along[:, None, None] * dN_c - n[:, :, None] * np.einsum("ti,tci->tc", step, dN)[:, None, :]
            J[slip_rows[:, :, None], xi[fr][:, None, :]] += np.einsum("tai,tic->tac", B, d_step) / L
            J[slip_rows, gamma_col[:, None]] = -np.einsum("tai,ti->ta", B, s)
            J[slip_rows[:, :, None], s_cols[:, None, :]] = -gamma[:, None, None] * B
            # friction rows: ∂f⊥ = P ∂f − ((f·∂n̂) n̂ + f_n ∂n̂) (own coordinates), ∂f_n = n̂·∂f + f·∂n̂ (own)
            normal_part = np.matmul(n[:, None, :], dF_t.reshape(q, 3, 2 * p)).reshape(q, p, 2)  # n̂·∂f: (q, p, 2)
            d_normal = normal_part.copy()
            d_normal[k, fr, :] += np.einsum("ti,tci->tc", f, dN)
            d_perp = dF_t - n[:, :, None, None] * normal_part[:, None, :, :]
            d_perp[k, :, fr, :] -= np.einsum("ti,tci->tc", f, dN)[:, None, :] * n[:, :, None] + f_n[:, None, None] * dN_c
            d_friction = d_perp + mu[:, None, None, None] * np.einsum("ti,tsc->tisc", s, d_normal)
            J[friction_rows, : 2 * p] = np.einsum("tai,tisc->tasc", B, d_friction).reshape(q, 2, 2 * p) / F
            J[friction_rows[:, :, None], s_cols[:, None, :]] = (mu * f_n)[:, None, None] * B / F
            J[plane_row[:, None], xi[fr]] = np.einsum("ti,tci->tc", s, dN)
            J[plane_row[:, None], s_cols] = n
            J[unit_row[:, None], s_cols] = s
            rate_perp = f_rate - np.einsum("ti,ti->t", f_rate, n)[:, None] * n
            rate[friction_rows] = np.einsum("tai,ti->ta", B, rate_perp + mu[:, None] * np.einsum("ti,ti->t", f_rate, n)[:, None] * s) / F
        return values, R, J, rate

    def _unknowns(self, coordinates: np.ndarray, slips: np.ndarray, directions: np.ndarray) -> np.ndarray:
        return np.concatenate([coordinates[self.slide].ravel(), slips[self.frictional], directions[self.frictional].ravel()])

    def _split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Slip coordinates (m, 2), slips γ (m,) and slip directions (m, 3) from the unknowns x of `slip_system`."""
        p, q = len(self.slide), len(self.frictional)
        coordinates, slips, directions = np.zeros((self.m, 2)), np.zeros(self.m), np.zeros((self.m, 3))
        coordinates[self.slide] = x[: 2 * p].reshape(p, 2)
        slips[self.frictional] = x[2 * p : 2 * p + q]
        directions[self.frictional] = x[2 * p + q :].reshape(q, 3)
        return coordinates, slips, directions

    def onset_directions(self, forces: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """(m, 3) the direction a node starts sliding in: opposite its tangential force, or where
        that vanishes (at the cone's apex) opposite the tangential part of its sticking force rate."""
        directions = np.zeros((self.m, 3))
        for source in (self.base_force_rates, forces):
            tangential = source - np.einsum("ij,ij->i", source, normals)[:, None] * normals
            size = np.linalg.norm(tangential, axis=1)
            use = size > 1e-12 * self.force_scale
            directions[use] = -tangential[use] / size[use, None]
        return directions

    def solve_sliding(self, rho: float, base: _Snapshot | None):
        """Slip coordinates (m, 2), slips (m,) and slip directions (m, 3) at ρ by damped Newton on the
        step from `base` (None: the interval's start), and the geometry and forces there (positions,
        normals, derivatives, normal derivatives, forces)."""
        zeros = np.zeros((self.m, 2))
        if len(self.slide) == 0:
            geometry = self.geometry(rho, zeros)
            return zeros, np.zeros(self.m), np.zeros((self.m, 3)), geometry + (self.forces(geometry[0], self.load_factor(rho)),)
        if base is None:
            coordinates, slips = zeros, np.zeros(self.m)
            directions = self._start_directions()
        else:
            coordinates = base.coordinates + base.coordinate_rates * (rho - base.rho)
            slips = base.slip_rates * (rho - base.rho)
            directions = base.directions
        start = self._step_start(base)

        def evaluate(x):
            values, residual, jacobian, _ = self.slip_system(rho, *self._split(x), start)
            return values, residual, jacobian

        start_x = self._unknowns(coordinates, slips, directions)
        # Full Newton steps first (near the cone's apex the system is ill-conditioned and a monotone
        # line search stalls where full steps converge); if they do not, a damped search from the guess.
        best = (np.inf, None, None)
        first = evaluate(start_x)
        initial = np.linalg.norm(first[1])
        for damped in (False, True):
            x = start_x
            values, residual, jacobian = first
            for _ in range(50):
                size = np.max(np.abs(residual))
                if size <= SLIP_TOLERANCE:
                    return (*self._split(x), values)
                if size < best[0]:
                    best = (size, x, values)
                try:
                    step = _solve_slip_system(self.layout, jacobian, -residual)
                except np.linalg.LinAlgError:
                    break
                if not (np.all(np.isfinite(step)) and np.max(np.abs(step)) <= MAX_SLIP_STEP):
                    break
                shrink = 1.0
                while True:
                    trial = self._unit_directions(x + shrink * step)
                    trial_values, trial_residual, trial_jacobian = evaluate(trial)
                    if not damped or np.linalg.norm(trial_residual) < np.linalg.norm(residual) or shrink <= 1e-3:
                        break
                    shrink *= 0.5
                x, values, residual, jacobian = trial, trial_values, trial_residual, trial_jacobian
                if not (np.all(np.isfinite(residual)) and np.linalg.norm(residual) <= 1e3 * max(initial, SLIP_TOLERANCE)):
                    break
                if np.max(np.abs(shrink * step)) < 1e-15:
                    break
        if best[0] <= SLIP_ACCEPT:
            return (*self._split(best[1]), best[2])
        node = int(self.state.nodes[self._row_node(int(np.argmax(np.abs(residual))))])
        raise NonConvergenceError(f"slip equations did not converge at parameter {rho:.12g} (node {node})", node=node, event="slide")

    def _step_start(self, base: _Snapshot | None) -> np.ndarray:
        """(m, 3) body-relative positions a step from `base` starts at (None: the interval's start)."""
        return self.state.relative if base is None else base.positions - self.centers(base.rho)[self.state.body]

    def _unit_directions(self, x: np.ndarray) -> np.ndarray:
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

    def _start_directions(self) -> np.ndarray:
        """Slip directions (m, 3) at the interval's start: opposite the tangential force (a slider's
        force is on its cone opposite its slip, f⊥ = −μ f_n ŝ); where that force vanishes (at the
        cone's apex), the slider's own slip velocity's if it has a clear one (over 1e-9 m per unit
        parameter), else opposite its sticking force rate (`onset_directions`)."""
        directions = self.onset_directions(self.state.forces, self.stick_normals)
        velocities = self.state.slip_velocities
        if velocities is not None:
            tangential = self.state.forces - np.einsum("ij,ij->i", self.state.forces, self.stick_normals)[:, None] * self.stick_normals
            speed = np.linalg.norm(velocities, axis=1)
            use = (np.linalg.norm(tangential, axis=1) <= 1e-12 * self.force_scale) & (speed > 1e-9)
            directions[use] = velocities[use] / speed[use, None]
        return directions

    def rate_system(self, snap: _Snapshot) -> tuple[np.ndarray, np.ndarray]:
        """∂R/∂x and ∂R/∂ρ of `slip_system` for a step starting at the snapshot (Δq = 0, γ = 0): the
        rate problem there, ẋ = −J⁻¹ ∂R/∂ρ while every slider goes on sliding.

        A slider at the cone's apex (`_apex_rows`) leaves its direction's rate undetermined (its
        friction rows lose their ŝ-columns): for it the direction is held at the instant
        (ṡ·(n̂ × ŝ) = 0) and only the cone's magnitude is kept, ŝ·d(f⊥ + μ f_n ŝ)/dρ = 0, as on a
        slip of fixed direction.
        """
        _, _, jacobian, rates = self.slip_system(snap.rho, snap.coordinates, np.zeros(self.m), snap.directions, self._step_start(snap))
        p, q = len(self.slide), len(self.frictional)
        for k in np.flatnonzero(self._apex_rows(snap)):
            t = self.frictional[k]
            s, basis = snap.directions[t], self.state.slip_basis[t]
            pair = 2 * p + 2 * k + np.arange(2)
            magnitude = (basis @ s) @ jacobian[pair], (basis @ s) @ rates[pair]
            jacobian[pair[0]], rates[pair[0]] = magnitude
            jacobian[pair[1]], rates[pair[1]] = 0.0, 0.0
            jacobian[pair[1], 2 * p + q + 3 * k + np.arange(3)] = np.cross(snap.normals[t], s)
        return jacobian, rates

    def _apex_rows(self, snap: _Snapshot) -> np.ndarray:
        """(f,) which frictional sliders are at the cone's apex, μ f_n ≤ APEX_FRACTION of the force
        scale (as a node that has just joined with no force): their slip direction is not
        determined by their force."""
        rows = self.frictional
        f_n = np.einsum("ij,ij->i", snap.forces[rows], snap.normals[rows])
        return self.mu[rows] * f_n <= APEX_FRACTION * self.force_scale

    def snapshot(self, rho: float, base: _Snapshot | None = None) -> _Snapshot:
        """The configuration at ρ, its sliders stepped from `base` (a snapshot at ρ_b ≤ ρ; None: the interval's start)."""
        coordinates, slips, directions, (positions, normals, derivatives, normal_derivatives, forces) = self.solve_sliding(rho, base)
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
            apex = self.frictional[self._apex_rows(snap)]
            if len(apex):
                # The direction a slider leaves the apex in is fixed by its slip, not by its
                # (vanishing) force: the rates are those of a short step (a forward difference of
                # the implicit solution) from the rates with the direction held, unless that step
                # does not solve or ends on the branch where an apex slider's friction would drive
                # its slip (γ < 0): then the rates with the direction held.
                h = APEX_STEP * self.length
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
        values, _, jacobian, rates = self.slip_system(snap.rho, snap.coordinates, snap.slips, snap.directions, self._step_start(base))
        coordinate_rates, _, _ = self._split(_solve_slip_system(self.layout, jacobian, -rates))
        return self._with_rates(snap, coordinate_rates, snap.slip_rates, values[2], values[3])

    def _with_rates(self, snap: _Snapshot, coordinate_rates, slip_rates, derivatives, normal_derivatives) -> _Snapshot:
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

    def free_points(self, snap: _Snapshot, rows: np.ndarray | slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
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

    def label(self, index: int) -> tuple[EventType, int, int]:
        """(type, node id, body index) of entry `index` of `event_values` (fixed per interval)."""
        if self._label_kinds is None:
            self._build_labels()
        return (str(self._label_kinds[index]), int(self._label_nodes[index]), int(self._label_bodies[index]))

    def event_values(self, snap: _Snapshot) -> np.ndarray:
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


@dataclass(frozen=True)
class _SlipLayout:
    """Where the equations and unknowns of `_Interval.slip_system` sit, for `_solve_slip_system`.

    local_rows: (f, 4) a frictional slider's own equations (its two slip rows, ŝ·n̂ and |ŝ|), which
    involve only its own unknowns, local_cols: (f, 6) (its ξ, γ and ŝ); global_rows: the friction
    rows (2f) and the frictionless sliders' rows (2g), coupled through the forces; free_cols: (2g,)
    the frictionless sliders' ξ.
    """

    local_rows: np.ndarray
    local_cols: np.ndarray
    global_rows: np.ndarray
    free_cols: np.ndarray


def _slip_layout(p: int, frictional: np.ndarray, frictionless: np.ndarray) -> _SlipLayout:
    """The layout of the slip system of p sliders, `frictional` and `frictionless` their positions among them."""
    q, k = len(frictional), np.arange(len(frictional))
    pair = np.arange(2)
    return _SlipLayout(
        local_rows=np.column_stack([2 * frictional, 2 * frictional + 1, 2 * p + 2 * q + k, 2 * p + 3 * q + k]).astype(np.int64),
        local_cols=np.column_stack([2 * frictional, 2 * frictional + 1, 2 * p + k, 2 * p + q + 3 * k[:, None] + np.arange(3)]).astype(
            np.int64
        ),
        global_rows=np.concatenate([(2 * p + 2 * k[:, None] + pair).ravel(), (2 * frictionless[:, None] + pair).ravel()]).astype(np.int64),
        free_cols=(2 * frictionless[:, None] + pair).ravel().astype(np.int64),
    )


def _solve_slip_system(layout: _SlipLayout, jacobian: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x with J x = rhs for J of the slip system's structure, by condensing each frictional slider's
    four own equations: its six unknowns are a particular solution plus its equations' two-dimensional
    null space (an SVD of its 4×6 block), which leaves a system of two unknowns per slider (2p instead
    of 2p + 4f: 27 times fewer operations in the factorisation with every slider frictional). Falls
    back to the full system where a slider's block is rank-deficient."""
    q = len(layout.local_rows)
    if q == 0:
        return np.linalg.solve(jacobian, rhs)
    rows, cols = layout.local_rows, layout.local_cols
    U, S, Vt = np.linalg.svd(jacobian[rows[:, :, None], cols[:, None, :]])  # (q, 4, 4), (q, 4), (q, 6, 6)
    if not S[:, -1].min() > 1e-12 * S[:, 0].max():
        return np.linalg.solve(jacobian, rhs)
    x = np.zeros(len(rhs))
    x[cols] = np.einsum("qji,qj->qi", Vt[:, :4, :], np.einsum("qij,qi->qj", U, rhs[rows]) / S)
    null = Vt[:, 4:, :]  # (q, 2, 6): each slider's null vectors
    coupled = jacobian[layout.global_rows]
    condensed = np.concatenate(
        [np.einsum("gqc,qac->gqa", coupled[:, cols], null).reshape(len(layout.global_rows), 2 * q), coupled[:, layout.free_cols]],
        axis=1,
    )
    amounts = np.linalg.solve(condensed, rhs[layout.global_rows] - coupled @ x)
    x[cols] += np.einsum("qa,qac->qc", amounts[: 2 * q].reshape(q, 2), null)
    x[layout.free_cols] = amounts[2 * q :]
    return x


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
        return _advance(problem, state, length, velocities, load_rate, step_fraction, tie_fraction, stop, max_events, progress)


def _advance(problem, state, length, velocities, load_rate, step_fraction, tie_fraction, stop, max_events, progress):
    start_parameter = state.parameter
    end = start_parameter + length
    tolerance = 1e-12 * max(length, 1e-300)
    tie = tie_fraction * max(length, 1e-300)
    events: list[ContactEvent3D] = []
    frames = [state]
    frame_events: list[tuple[int, ...]] = [()]
    stopped = None
    framed = 0
    configurations = _Configurations(problem)
    margin = WATCH_MARGIN * float(np.ptp(problem.rest, axis=0).max())

    def record(current: SolidState) -> None:
        nonlocal framed
        frames.append(current)
        frame_events.append(tuple(range(framed, len(events))))
        framed = len(events)

    def settle(current: SolidState, watch: np.ndarray, released: frozenset = frozenset()):
        """Settle `current` (`released`: the nodes its events just released); then every free
        candidate is checked: one inside a body (its A event was missed: not watched) is returned in
        `missed`, the watch set grows by those within the margin."""
        settled, cascade, watch, interval, start = _settle(problem, configurations, current, watch, velocities, load_rate, length, released)
        if _all_watched(problem, settled, watch):
            return settled, cascade, watch, interval, start, watch[:0]
        missed, near = _unwatched(interval, start, watch, margin)
        if len(near):
            watch = np.union1d(watch, near)
            interval = _make_interval(problem, configurations, settled, watch, velocities, load_rate, length)
            start = interval.snapshot(settled.parameter)
        return settled, cascade, watch, interval, start, missed

    try:
        free = np.setdiff1d(problem.candidates, state.nodes)
        if len(problem.candidates) <= WATCH_ALL:
            margin = np.inf
        watch = free[_nearest_gaps(problem, free, problem.rest[free] + state.displacements[free], state.centers) < margin]
        state, cascade, watch, interval, start, _ = settle(state, watch)
        check_frame(problem, state, interval, start)
        events.extend(cascade)
        if events:
            record(state)
            if stop is not None:  # the starting cascade may already end the run
                stopped = stop(state)
        while stopped is None and state.parameter < end - tolerance and length > 0:
            stall = None
            try:
                hit, final = _next_event(interval, start, end, step_fraction * length, tie, tolerance)
            except _NoContinuation as error:  # stepped through from where the sliders' path stops
                stall, hit, final = error, [], error.snapshot
            if progress is not None:
                progress((final.rho - start_parameter) / length)
            if hit is None:
                missed = watch[:0] if _all_watched(problem, state, watch) else _unwatched(interval, final, watch, margin)[0]
                if len(missed):  # an unwatched node entered a body before the end: redo with it watched
                    watch, interval, start = _rewatch(problem, configurations, state, watch, missed, velocities, load_rate, length)
                    continue
                state = _state_at(interval, final)
                check_frame(problem, state, interval, final)
                break
            applied = _apply(problem, interval, _state_at(interval, final), final, hit)
            released = np.setdiff1d(state.nodes, applied.nodes)  # watched from now on
            hit_events = [ContactEvent3D(kind, problem.bodies[body].name, node, final.rho) for kind, node, body in hit]
            recorded = len(events)
            try:
                try:
                    if stall is not None:
                        raise stall.error
                    after, cascade, new_watch, new_interval, new_start, missed = settle(
                        applied, np.union1d(watch, released), frozenset(released.tolist())
                    )
                    if not len(missed):
                        events.extend(hit_events + cascade)
                        _check_progress(events, framed, tie)
                except NonConvergenceError as error:
                    del events[recorded:]
                    stepped, cascade = _step_through(
                        problem,
                        configurations,
                        applied,
                        np.union1d(watch, released),
                        velocities,
                        load_rate,
                        length,
                        min(step_fraction * length, end - applied.parameter),
                        error,
                    )
                    after, settled, new_watch, new_interval, new_start, missed = settle(stepped, np.union1d(watch, released))
                    if not len(missed):
                        events.extend(hit_events + cascade + settled)
            except _Underconstrained:
                # The run ends on the configuration these events made (its field: the one at the events).
                del events[recorded:]
                events.extend(hit_events)
                state = applied
                raise
            if len(missed):
                watch, interval, start = _rewatch(problem, configurations, state, watch, missed, velocities, load_rate, length)
                continue
            state, watch, interval, start = after, new_watch, new_interval, new_start
            check_frame(problem, state, interval, start)
            record(state)
            check_event_count(events, max_events)
            if stop is not None and (reason := stop(state)) is not None:
                stopped = reason
                break
    except AdvanceStopped as reason:
        stopped = str(reason)
    except _Underconstrained as error:
        stopped = f"underconstrained: {error}"
    if frames[-1] is not state or framed < len(events):
        record(state)
    _evaluate_states(frames)
    return SolidAdvance(state, tuple(events), tuple(frames), tuple(frame_events), stopped)


FRAME_FORCE_TOLERANCE = 1e-7
"""Per-frame check (`check_frame`), relative to the frame's force scale F (the larger of its largest
contact force and the interval's force scale): normal forces ≥ −tol·F, sticking |f_t| ≤ μ f_n + tol·F,
sliding ones on the cone and opposite their slip, |f⊥ + μ f_n ŝ| ≤ tol·F. Events within the tie
tolerance (1e-9 of the range) are made together at the earliest, so a node that joins that early
starts with a force of that order against the interval's scale; 1e-7 leaves a margin of 100."""
FRAME_GAP_TOLERANCE = 1e-6
"""No free candidate node deeper than this fraction of the solid's size inside a body: the depth at
which a node just released (which sits where its last, tolerance-sized force left it) is brought back."""
FRAME_EQUILIBRIUM_TOLERANCE = 1e-8
"""Σf + λΣL and Σ X×(f + λL) (rest positions about the centroid) within this fraction of Σ|f| + Σ|L|
(times the solid's size for moments; L the full load): what the frame's forces and the load leave unbalanced."""


def check_frame(problem: SolidProblem, state: SolidState, interval: _Interval, snap: _Snapshot) -> None:
    """Raise `ContactInvariantError` unless `state` (made from `snap` of `interval`) is a mechanically
    valid frame: compressive normal forces, sticking forces inside the Coulomb cone, frictional
    sliders on it with their friction opposite their slip (f⊥ = −μ f_n ŝ, slip rate ≥ 0), no free
    candidate node inside a body, and equilibrium of the contact forces with the load (tolerances:
    FRAME_FORCE_TOLERANCE, FRAME_GAP_TOLERANCE, FRAME_EQUILIBRIUM_TOLERANCE, RATE_TOLERANCE)."""
    forces, normals = snap.forces, snap.normals
    scale = max(interval.force_scale, float(np.abs(forces).max()) if len(forces) else 0.0)
    tolerance = FRAME_FORCE_TOLERANCE * scale
    f_n = np.einsum("ij,ij->i", forces, normals)
    tangential = forces - f_n[:, None] * normals
    size = np.linalg.norm(tangential, axis=1)
    mu, dofs = interval.mu, state.slip_dofs
    checks = {
        "tension": f_n < -tolerance,
        "cone": (dofs == 0) & (size > mu * f_n + tolerance),
        "off_cone": (dofs == 1) & (np.linalg.norm(tangential + (mu * f_n)[:, None] * snap.directions, axis=1) > tolerance),
        "slip_direction": (dofs == 1) & (snap.slip_rates * interval.length < -RATE_TOLERANCE),
        "frictionless": (dofs == 2) & (size > tolerance),
    }
    for invariant, broken in checks.items():
        if np.any(broken):
            _invariant_error(problem, invariant, state.nodes[broken], state.body[broken], state.parameter)
    free, points = _candidate_points(interval, snap)
    centers = interval.centers(snap.rho)
    for k, body in enumerate(problem.bodies):
        inside = body.shape.gap(points - centers[k]) < -FRAME_GAP_TOLERANCE * interval.size
        if np.any(inside):
            _invariant_error(problem, "penetration", free[inside], np.full(int(inside.sum()), k), state.parameter)
    rest = problem.rest - problem.rest.mean(axis=0)
    load = snap.load_factor * problem.load.reshape(-1, 3)
    net_force = forces.sum(axis=0) + load.sum(axis=0)
    net_moment = np.cross(rest[state.nodes], forces).sum(axis=0) + np.cross(rest, load).sum(axis=0)
    magnitude = np.abs(forces).sum() + np.abs(problem.load).sum()
    if (
        np.abs(net_force).max() > FRAME_EQUILIBRIUM_TOLERANCE * magnitude
        or np.abs(net_moment).max() > FRAME_EQUILIBRIUM_TOLERANCE * magnitude * interval.size
    ):
        raise ContactInvariantError(
            f"frame at parameter {state.parameter:.12g} out of equilibrium: net force {net_force.tolist()} N, "
            f"net moment {net_moment.tolist()} N·m",
            "equilibrium",
            {"": ()},
            state.parameter,
        )


def _invariant_error(problem: SolidProblem, invariant: str, nodes: np.ndarray, bodies: np.ndarray, parameter: float):
    violations: dict[str, tuple[int, ...]] = {}
    for node, k in zip(nodes.tolist(), bodies.tolist()):
        violations.setdefault(problem.bodies[k].name, ())
        violations[problem.bodies[k].name] += (int(node),)
    described = "; ".join(f"{name}: nodes {list(found)}" for name, found in violations.items())
    raise ContactInvariantError(f"frame at parameter {parameter:.12g} breaks '{invariant}' ({described})", invariant, violations, parameter)


def _check_progress(events: list[ContactEvent3D], new: int, tie: float) -> None:
    """Raise NonConvergenceError when the events from index `new` on repeat, at the parameter of the
    events before them (within `tie`), a transition made there more than MAX_REPEATS times: a stick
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
    if len(at_instant) <= MAX_REPEATS:
        return
    counts: dict[tuple[str, int], int] = {}
    for event in at_instant:
        counts[(event.type, event.node)] = counts.get((event.type, event.node), 0) + 1
    (kind, node), repeats = max(counts.items(), key=lambda item: item[1])
    if repeats > MAX_REPEATS:
        raise NonConvergenceError(
            f"event {kind} at node {node} repeats {repeats} times at parameter {rho:.12g}: stick and slip "
            "alternate without progress (no quasi-static continuation)",
            node=node,
            event=kind,
        )


def _all_watched(problem: SolidProblem, state: SolidState, watch: np.ndarray) -> bool:
    return not len(np.setdiff1d(np.setdiff1d(problem.candidates, state.nodes), watch))


def _nearest_gaps(problem: SolidProblem, nodes: np.ndarray, points: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Smallest gap (s,) of points (s, 3) of `nodes` to any body, metres (inf without bodies)."""
    gaps = np.full(len(nodes), np.inf)
    for k, body in enumerate(problem.bodies):
        gaps = np.minimum(gaps, body.shape.gap(points - centers[k]))
    return gaps


def _candidate_points(interval: _Interval, snap: _Snapshot, contacts: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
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


def _unwatched(interval: _Interval, snap: _Snapshot, watch: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Free candidates outside `watch`: those inside a body (missed), and those within `margin` of one."""
    free, points = _candidate_points(interval, snap)
    outside = ~np.isin(free, watch)
    gaps = _nearest_gaps(interval.problem, free[outside], points[outside], interval.centers(snap.rho))
    return free[outside][gaps <= -1e-9 * interval.size], free[outside][gaps < margin]


def _rewatch(problem, configurations, state, watch, missed, velocities, load_rate, length):
    """The interval from `state` again, watching the `missed` nodes too; (watch, interval, start snapshot)."""
    watch = np.union1d(watch, missed)
    log.debug("redoing the interval from parameter %.12g watching nodes %s", state.parameter, missed.tolist())
    interval = _make_interval(problem, configurations, state, watch, velocities, load_rate, length)
    return watch, interval, interval.snapshot(state.parameter)


def _make_interval(problem, configurations: _Configurations, state, watch, velocities, load_rate, length) -> _Interval:
    interval = _Interval(problem, state, velocities, load_rate, configurations.get(state.nodes, watch))
    rate_scale = np.abs(interval.blocks.C).max() * np.abs(velocities).max() * length
    load_scale = np.abs(interval.load_forces).max() * max(abs(load_rate) * length, state.load_factor)
    current = np.abs(state.forces).max() if len(state.forces) else 0.0
    interval.force_scale = max(current, rate_scale, load_scale, 1e-300)
    interval.length = length if length > 0 else 1.0
    return interval


def _next_event(interval: _Interval, start: _Snapshot, end: float, step: float, tie: float, tolerance: float):
    """Locate the first event in (ρ_l, end] from the snapshot at the interval's start; return (events or None, snapshot there)."""
    rho0 = interval.state.parameter
    if len(interval.slide) == 0:
        roots = [r for r in interval.affine_roots(start, end - rho0) if r[0] > rho0 + tolerance]
        hit, rho_hit = _earliest(roots, tie)
        final = interval.snapshot(rho_hit if hit else end)
        return hit, final
    values0 = interval.event_values(start)
    armed = values0 > ARM_LEVEL
    # An unarmed function is located where it falls ARM_LEVEL below its start (or below zero).
    level = np.where(armed, 0.0, ARM_LEVEL + np.maximum(-values0, 0.0))
    previous, previous_values, rho = start, values0, rho0
    while rho < end - tolerance:
        rho_next = rho + step if rho + step < end - tolerance else end
        failure = None
        try:
            current = interval.snapshot(rho_next, previous)
        except NonConvergenceError as error:
            failure = error
            current = _last_solvable(interval, previous, rho_next, tolerance)
        values = interval.event_values(current)
        crossed = np.flatnonzero(values + level <= 0)
        if failure is not None and not len(crossed):
            # The slip system has no solution beyond ρ_c: a sliding node's force has reached the
            # cone's apex (f = 0), i.e. its contact breaks there (event B at the domain boundary).
            f_n = np.einsum("ij,ij->i", current.forces, current.normals) / interval.force_scale
            apex = [t for t in interval.slide if f_n[t] <= 1e-7]
            if not apex:
                raise _NoContinuation(current, failure)
            nodes, bodies = interval.state.nodes, interval.state.body
            return [("B", int(nodes[t]), int(bodies[t])) for t in apex], current
        if len(crossed):
            try:
                return _first_crossing(interval, previous, previous_values + level, current, values + level, crossed, level, tie, tolerance)
            except NonConvergenceError as error:
                raise _NoContinuation(previous, error) from None
        level[values > ARM_LEVEL] = 0.0
        previous, previous_values, rho = current, values, rho_next
    return None, previous


def _first_crossing(
    interval,
    left: _Snapshot,
    left_values,
    right: _Snapshot,
    right_values,
    crossed: np.ndarray,
    level: np.ndarray,
    tie: float,
    tolerance: float,
):
    """The earliest root among the event functions that changed sign on [left, right], and its ties.

    The functions are the event values plus `level` (the depth below zero at which an unarmed one
    is located; `left_values`, `right_values` include it). Refine the function whose linearly
    interpolated crossing is first; any other crossed function already ≤ 0 at that root crosses
    earlier and is refined instead, until none does. Functions ≤ 0 at the root plus `tie` are
    processed with it.
    """
    span = right.rho - left.rho
    with np.errstate(divide="ignore", invalid="ignore"):
        estimates = left.rho + span * left_values[crossed] / (left_values[crossed] - right_values[crossed])
    order = crossed[np.argsort(estimates)]
    index, hi, hi_value = int(order[0]), right, right_values[int(order[0])]
    while True:
        rho_hit, at_hit = _refine(interval, left, left_values[index], hi, hi_value, index, level[index], tolerance)
        values = interval.event_values(at_hit) + level
        earlier = [int(i) for i in order if i != index and values[i] < 0 and rho_hit > left.rho + tolerance]
        if not earlier:
            break
        index, hi = earlier[0], at_hit
        hi_value = values[index]
    after = min(rho_hit + tie, hi.rho)
    # Only functions that crossed in the bracket can cross by `after`; one still clearly positive
    # there by its derivative (twice the linear reach) cannot, and needs no extra solve.
    tied_values = values
    for i in order:
        if i != index and values[i] > 0 and after > rho_hit:
            rate = interval.event_value(at_hit, int(i))[1]
            if not values[i] + 2.0 * min(rate, 0.0) * (after - rho_hit) > 0:  # NaN rate (D): solve
                at_after = interval.snapshot(after, left)
                tied_values = interval.event_values(at_after) + level
                break
    together = {interval.label(index)} | {interval.label(int(i)) for i in order if tied_values[i] <= 0 or values[i] <= 0}
    hit = sorted(together, key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]))
    return hit, at_hit


def _refine(
    interval: _Interval,
    left: _Snapshot,
    left_value: float,
    right: _Snapshot,
    right_value: float,
    index: int,
    level: float,
    tolerance: float,
):
    """Root (ρ, snapshot there) of event function `index` plus `level`, positive at `left` and ≤ 0 at `right`.

    Newton on the analytic derivative of the event function along the sliders' step from the left
    snapshot (`_Interval.along_path`), kept inside the shrinking bracket (bisection when a step
    leaves it); to `tolerance` in ρ. Slip rates (D) have no cheap derivative: Brent.
    """

    def at(rho: float) -> _Snapshot:
        return interval.snapshot(rho, left)

    if interval.label(index)[0] == "D":
        rho = _root(lambda r: interval.event_value(at(r), index)[0] + level, left.rho, right.rho, tolerance)
        return rho, right if rho == right.rho else at(rho)
    lo, g_lo, hi, g_hi = left.rho, left_value, right.rho, right_value
    rate = interval.event_value(left, index)[1]
    rho = lo - g_lo / rate if rate < 0 else np.nan
    if not lo < rho < hi:
        rho = lo + (hi - lo) * g_lo / (g_lo - g_hi) if g_lo > g_hi else hi
    for _ in range(200):
        snap = at(rho)
        value, rate = interval.event_value(interval.along_path(snap, left), index)
        value += level
        if value > 0:
            lo, g_lo = rho, value
        else:
            hi, g_hi = rho, value
        newton = rho - value / rate if rate != 0 else np.nan
        if abs(newton - rho) <= tolerance or hi - lo <= tolerance:
            return rho, snap
        rho = newton if lo < newton < hi else 0.5 * (lo + hi)
    return rho, snap


def _last_solvable(interval: _Interval, left: _Snapshot, right: float, tolerance: float) -> _Snapshot:
    """Bisect (left.ρ, right) for the last ρ where the slip system of a step from `left` still
    solves; its snapshot (stepped from `left`, as every snapshot an event is refined on)."""
    good, lo, hi = left, left.rho, right
    while hi - lo > tolerance:
        middle = 0.5 * (lo + hi)
        try:
            good = interval.snapshot(middle, left)
            lo = middle
        except NonConvergenceError:
            hi = middle
    return good


class _NoContinuation(Exception):
    """The sliders' path stops inside an interval (the slip equations have no solution past
    `snapshot`, and no slider's force is at the cone's apex there): the engine steps through from
    `snapshot` (`_step_through`); `error` is raised if that fails."""

    def __init__(self, snapshot: _Snapshot, error: NonConvergenceError) -> None:
        super().__init__(str(error))
        self.snapshot = snapshot
        self.error = error


def _root(function: Callable[[float], float], a: float, b: float, tolerance: float) -> float:
    """Brent's root in [a, b] of an event function positive at a and ≤ 0 at b (as sampled).

    Re-solving at b from another guess can move a value sampled at the round-off level to the
    other side of zero; the crossing is then at b itself.
    """
    if function(b) > 0:
        return b
    return brentq(function, a, b, xtol=tolerance, rtol=4 * np.finfo(float).eps)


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


def _apply(problem: SolidProblem, interval: _Interval, state: SolidState, snap: _Snapshot, hit) -> SolidState:
    """Make the transitions of simultaneous events at `state` (= the snapshot's); forces are settled by `_settle`."""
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
        elif kind == "C":
            basis[t] = problem.bodies[k].shape.tangent_basis(state.relative[t][None])[0]
            dofs[t] = 2 if problem.bodies[k].mu == 0.0 else 1
        elif kind == "D":
            dofs[t] = 0
            basis[t] = np.zeros((2, 3))
    free_index = {int(q): i for i, q in enumerate(interval.free)}
    joining = [node for kind, node, _ in hit if kind == "A"]
    if joining:
        _prefetch_columns(interval, snap, joining)
    for kind, node, k in hit:
        if kind == "A":
            shape = problem.bodies[k].shape
            point = shape.project(interval.free_points(snap, [free_index[node]])[0][0] - state.centers[k])
            frictionless = problem.bodies[k].mu == 0.0
            nodes.append(node)
            body.append(k)
            dofs.append(2 if frictionless else 0)
            basis.append(shape.tangent_basis(point[None])[0] if frictionless else np.zeros((2, 3)))
            relative.append(point)
            forces.append(np.zeros(3))
    keep = [t for t in range(len(nodes)) if t not in remove]
    return replace(
        state,
        nodes=np.array([nodes[t] for t in keep], dtype=np.int64),
        body=np.array([body[t] for t in keep], dtype=np.int64),
        slip_dofs=np.array([dofs[t] for t in keep], dtype=np.int64),
        slip_basis=np.array([basis[t] for t in keep]).reshape(-1, 2, 3),
        relative=np.array([relative[t] for t in keep]).reshape(-1, 3),
        forces=np.array([forces[t] for t in keep]).reshape(-1, 3),
        slip_velocities=None,
    )


PREFETCH_NODES = 15
"""Nodes expected next in contact whose K⁺ columns are solved for with those of a new contact not cached yet."""


def _prefetch_columns(interval: _Interval, snap: _Snapshot, joining: list[int]) -> None:
    """Solve for the K⁺ columns of the nodes joining the contact set together with those of the
    watched nodes expected to reach a body next (gap over closing rate), in one blocked solve (per
    column several times cheaper than one solve per node)."""
    red: ContactReduction = interval.problem.reduction
    if np.all(red.is_cached((3 * np.asarray(joining)[:, None] + np.arange(3)).ravel())):
        return
    points, rates = interval.free_points(snap)
    centers = interval.centers(snap.rho)
    soonest = np.full(len(interval.free), np.inf)
    for k, body in enumerate(interval.problem.bodies):
        relative = points - centers[k]
        closing = -body.shape.gap_rate(relative, rates - interval.velocities[k])
        with np.errstate(divide="ignore"):
            soonest = np.minimum(soonest, np.where(closing > 0, np.maximum(body.shape.gap(relative), 0.0) / closing, np.inf))
    nodes = np.concatenate([np.asarray(joining, dtype=np.int64), interval.free[np.argsort(soonest)]])
    dofs = (3 * nodes[:, None] + np.arange(3)).ravel()
    new = dofs[~red.is_cached(dofs)]
    if len(new):
        red.cache_columns(new[: 3 * (len(joining) + PREFETCH_NODES)])


def _recompute(problem: SolidProblem, force_scale: float, state: SolidState) -> SolidState:
    """Forces and field of a state whose contact configuration just changed (same ρ, same positions)."""
    try:
        interval = _Interval(problem, state, np.zeros_like(state.centers), 0.0)
    except _Underconstrained:
        return state
    load_scale = np.abs(interval.load_forces).max() * state.load_factor
    interval.force_scale = max(force_scale, load_scale, 1e-300)
    return _state_at(interval, interval.snapshot(state.parameter))


def _settle(problem, configurations, state, watch, velocities, load_rate, length, released=frozenset(), max_rounds: int | None = None):
    """Cascade the zero-length transitions a new configuration needs at once.

    released: nodes the events that led here released. Returns (settled state with forces and
    field, events, the watch set with the nodes released, the interval from the settled state,
    its start snapshot).
    """
    events: list[ContactEvent3D] = []
    rounds = max_rounds or 4 * (len(state.nodes) + 5)
    seen: dict[tuple[str, int], int] = {}
    for _ in range(rounds):
        interval = _make_interval(problem, configurations, state, watch, velocities, load_rate, length)
        snap = interval.snapshot(state.parameter)
        hit = _immediate(interval, snap, released | {node for kind, node in seen if kind == "B"})
        if not hit:
            # The interval stays valid from the settled state: its slip coordinates start where the
            # state's nodes were before any zero-length slip.
            return _state_at(interval, snap), events, watch, interval, snap
        for kind, node, body in hit:
            key = (kind, node)
            seen[key] = seen.get(key, 0) + 1
            if seen[key] > MAX_REPEATS:
                raise NonConvergenceError(
                    f"event {kind} at node {node} repeats without progress at parameter {state.parameter:.12g}",
                    node=node,
                    event=kind,
                )
            events.append(ContactEvent3D(kind, problem.bodies[body].name, node, state.parameter))
        letting_go = [node for kind, node, _ in hit if kind == "B"]
        if letting_go:
            watch = np.union1d(watch, letting_go)
        state = _apply(problem, interval, _state_at(interval, snap), snap, hit)
    raise NonConvergenceError(f"zero-length events do not settle at parameter {state.parameter:.12g}")


IMPLICIT_STEP = 1e-4
"""The first step (fraction of the phase's length) `_step_through` takes past an instant with no
quasi-static continuation; it grows fourfold while the step does not solve, up to the sampling step."""


def _step_through(problem, configurations, state, watch, velocities, load_rate, length, max_step, error):
    """One backward-Euler step past an instant where the rate problem has no continuation (a fold of
    the sliding path, where a slider softens as it slides: stick and slip alternate, or the slip
    equations have no solution at zero length; `error` says which). Returns the state at ρ + h and
    the stick/slip transitions made at ρ for the step (`_implicit_step`); raises `error` if no
    step up to `max_step` (at most to the end of the phase) solves."""
    h = min(IMPLICIT_STEP * length, max_step)
    while h > 0:
        try:
            stepped, events = _implicit_step(problem, configurations, state, watch, velocities, load_rate, length, h)
        except NonConvergenceError:
            if h >= max_step:
                break
            h = min(4.0 * h, max_step)
            continue
        log.debug("stepped through parameter %.12g by %.3g (%s)", state.parameter, h, error)
        return stepped, events
    raise error


def _implicit_step(problem, configurations, state, watch, velocities, load_rate, length, h):
    """The step from `state` (at ρ) to ρ + h with its stick/slip modes found by an active set on the
    step's end: a sticking node whose force ends outside its cone slides for the step, a slider
    whose step runs against its friction (γ < 0) sticks, until the modes repeat or hold."""
    current, events, seen = state, [], set()
    rho = state.parameter + h
    while True:
        interval = _make_interval(problem, configurations, current, watch, velocities, load_rate, length)
        _, slips, _, (_, normals, _, _, forces) = interval.solve_sliding(rho, None)
        f_n = np.einsum("ij,ij->i", forces, normals)
        size = np.linalg.norm(forces - f_n[:, None] * normals, axis=1)
        dofs = current.slip_dofs
        slide = (dofs == 0) & (interval.mu > 0) & (size > interval.mu * f_n + ARM_LEVEL * interval.force_scale)
        stick = (dofs == 1) & (slips < -ARM_LEVEL)
        hit = [("C", int(current.nodes[t]), int(current.body[t])) for t in np.flatnonzero(slide)]
        hit += [("D", int(current.nodes[t]), int(current.body[t])) for t in np.flatnonzero(stick)]
        if not hit:
            return _state_at(interval, interval.snapshot(rho)), events
        seen.add(dofs.tobytes())
        current = _apply(problem, interval, current, None, hit)
        if current.slip_dofs.tobytes() in seen:
            raise NonConvergenceError(f"the stick/slip modes of an implicit step from parameter {state.parameter:.12g} cycle")
        events.extend(ContactEvent3D(kind, problem.bodies[body].name, node, state.parameter) for kind, node, body in hit)


def _immediate(interval: _Interval, snap: _Snapshot, released: frozenset = frozenset()):
    """Transitions inconsistent from the start: value at its limit and moving the wrong way.

    released: nodes released (B) earlier in this cascade.
    Contact changes (B, A) and the unconditional friction one (a sticking force outside its cone:
    C) come first. Only then, if a sticking node on its cone would leave it or a slip would
    reverse, the stick/slip modes of every node on its cone are chosen together
    (`_friction_modes`): flipping them one at a time can cycle. A rate counts as moving the wrong
    way only beyond RATE_TOLERANCE (its change over the phase against its scale): a rate that is
    zero but for round-off (as every slip rate while the solid is carried rigidly) decides nothing.
    """
    scale = interval.force_scale
    force_rate_tolerance = RATE_TOLERANCE * scale / interval.length
    gap_rate_tolerance = RATE_TOLERANCE * interval.size / interval.length
    nodes, bodies = interval.state.nodes, interval.state.body
    f_n = np.einsum("ij,ij->i", snap.forces, snap.normals)
    df_n = np.einsum("ij,ij->i", snap.force_rates, snap.normals)
    release = (f_n <= 1e-9 * scale) & ((df_n < -force_rate_tolerance) | (f_n < -1e-9 * scale))
    tangential = snap.forces - f_n[:, None] * snap.normals
    tangential_rate = snap.force_rates - df_n[:, None] * snap.normals
    size = np.linalg.norm(tangential, axis=1)
    g = interval.mu * f_n - size
    along = np.einsum("ij,ij->i", tangential, tangential_rate) / np.maximum(size, 1e-300)
    dg = interval.mu * df_n - np.where(size > 1e-12 * scale, along, np.linalg.norm(tangential_rate, axis=1))
    # A sticking node at the cone's apex (f = 0) whose force would leave the cone sideways, or that
    # was released earlier in this cascade and came back, slides before it is released: held in
    # all three directions it may pull, sliding it may not (neither free nor sticking is consistent).
    returned = np.isin(nodes, list(released)) & (interval.mu > 0)
    apex = release & (interval.state.slip_dofs == 0) & (np.abs(f_n) <= 1e-9 * scale)
    apex_slip = apex & (((size <= 1e-9 * scale) & (dg < -force_rate_tolerance)) | returned)
    # A slider at the apex that came back the same way keeps sliding (with its force at the apex):
    # released it penetrates, sticking it leaves its cone, and releasing it again would cycle.
    grazing = release & returned & (interval.state.slip_dofs == 1) & (np.abs(f_n) <= 1e-9 * scale)
    release &= ~(apex_slip | grazing)
    sticking = ~release & (interval.state.slip_dofs == 0)
    outside = sticking & (g < -1e-9 * scale)
    on_cone = sticking & ~outside & (g <= 1e-9 * scale)
    hit = [("B", int(nodes[t]), int(bodies[t])) for t in np.flatnonzero(release)]
    hit.extend(("C", int(nodes[t]), int(bodies[t])) for t in np.flatnonzero(outside))
    reversing = snap.slip_rates[interval.frictional] * interval.length < -RATE_TOLERANCE
    if len(interval.free):
        points, rates = interval.free_points(snap)
        centers = interval.centers(snap.rho)
        for k, body in enumerate(interval.problem.bodies):
            relative = points - centers[k]
            gap = body.shape.gap(relative)
            gap_rate = body.shape.gap_rate(relative, rates - interval.velocities[k])
            # Inside a body (moved there by a zero-length slip of the others) or reaching it. A node
            # just released sits where its last, tolerance-sized force left it: only a clear
            # penetration brings it back at once (held, it pulls; free, it may still close: the
            # A event of the next interval takes it back once it is ARM_LEVEL inside).
            just_released = np.isin(interval.free, list(released))
            inside = gap < np.where(just_released, -1e-6, -1e-9) * interval.size
            reaching = (gap <= 1e-9 * interval.size) & (gap_rate < -gap_rate_tolerance) & ~just_released
            touching = np.flatnonzero(inside | reaching)
            hit.extend(("A", int(interval.free[q]), k) for q in touching)
    if not hit and (np.any(on_cone & (dg < -force_rate_tolerance)) or np.any(reversing)):
        hit = _friction_modes(interval, snap, np.flatnonzero(on_cone))
    return sorted(hit, key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]))


def _friction_modes(interval: _Interval, snap: _Snapshot, on_cone: np.ndarray):
    """Consistent stick/slip modes at this instant for the sliders and the sticking nodes on their cones.

    Every such node t may slide along its slip direction ŝ_t (a slider keeps its own; a sticking
    node takes −f⊥/|f⊥|, as at an onset) at a rate z_t ≥ 0; frictionless sliders move freely with
    no tangential force (bilateral, eliminated). The rates of the cone functions
    w_t = d(μ f_n − |f⊥|)/dρ = μ(n̂·ḟ + f·dn̂) + ŝ·ḟ − f_n ŝ·dn̂ are affine in z, w = M z + q: the
    linear complementarity problem z ≥ 0, w ≥ 0, zᵀw = 0 (slide with z > 0 staying on the cone, or
    stick with the cone function not decreasing), solved by Lemke's method. Returns the
    transitions (C, D).
    """
    problem, state = interval.problem, _state_at(interval, snap)
    dofs, basis = state.slip_dofs.copy(), state.slip_basis.copy()
    for t in on_cone:
        basis[t] = problem.bodies[int(state.body[t])].shape.tangent_basis(state.relative[t][None])[0]
        dofs[t] = 1
    trial = _Interval(problem, replace(state, slip_dofs=dofs, slip_basis=basis), interval.velocities, interval.load_rate, interval.config)
    trial.force_scale, trial.length = interval.force_scale, interval.length
    directions = trial.onset_directions(snap.forces, snap.normals)
    directions[interval.frictional] = snap.directions[interval.frictional]
    rows, free = trial.frictional, trial.frictionless
    _, normals, tangents, normal_derivatives = trial.geometry(snap.rho, np.zeros((trial.m, 2)))
    m = trial.m
    stiffness = trial.blocks.C.reshape(m, 3, m, 3)
    # Unknown rates y = (z of the frictional candidates, ξ̇ of the frictionless sliders): per unit
    # of each, the force rates on every contact node (m, 3, k) and the normal rates of its own node.
    velocity = np.concatenate([directions[rows], tangents[free].reshape(-1, 3)]).reshape(-1, 3)
    owner = np.concatenate([rows, np.repeat(free, 2)]).astype(np.int64)
    own_xi = np.concatenate([np.einsum("tci,ti->tc", basis[rows], directions[rows]), np.tile(np.eye(2), (len(free), 1))])
    force_columns = np.einsum("aijk,jk->aij", stiffness[:, :, owner, :], velocity)
    normal_columns = np.einsum("jc,jci->ji", own_xi, normal_derivatives[owner])  # (k, 3) on node owner[j]
    f, n, f_rate = snap.forces, normals, trial.base_force_rates
    f_n = np.einsum("ij,ij->i", f, n)
    # w_t per unit of y_j: (μn̂ + ŝ)·ḟ on every row, and on y_j's own node (μf − f_n ŝ)·dn̂.
    weights = trial.mu[rows, None] * n[rows] + directions[rows]
    W = np.einsum("ti,tij->tj", weights, force_columns[rows])
    w0 = np.einsum("ti,ti->t", weights, f_rate[rows])
    own = (owner[None, :] == rows[:, None]) * np.einsum(
        "ti,ji->tj", trial.mu[rows, None] * f[rows] - f_n[rows, None] * directions[rows], normal_columns
    )
    W += own
    # frictionless rows (t, a): t̂_a·(ḟ − f_n dn̂ on its own node) = 0
    E = np.einsum("tai,tij->taj", tangents[free], force_columns[free])
    E -= (owner[None, None, :] == free[:, None, None]) * f_n[free, None, None] * np.einsum("tai,ji->taj", tangents[free], normal_columns)
    E = E.reshape(2 * len(free), len(owner))
    e0 = np.einsum("tai,ti->ta", tangents[free], f_rate[free]).ravel()
    q_count = len(rows)
    M, q = W[:, :q_count], w0
    if len(free):
        coupling = np.linalg.solve(E[:, q_count:], np.column_stack([E[:, :q_count], e0]))
        M = M - W[:, q_count:] @ coupling[:, :-1]
        q = q - W[:, q_count:] @ coupling[:, -1]
    scale = trial.force_scale
    try:
        sliding = solve_lcp(M / scale, q / scale) * trial.length / trial.size > RATE_TOLERANCE
    except ComplementarityError:
        # A slider's own cone function can fall as it slides over a curved tip under a large nodal
        # force (the tip's normal turns toward the slip by dz/r: −(1 + μ²) f_n/r per unit slip,
        # against the contact stiffness): M is then no P-matrix and may admit no quasi-static rate.
        worst = int(state.nodes[rows[int(np.argmin(np.diag(M)))]])
        raise NonConvergenceError(
            f"no consistent stick/slip modes for the nodes on their friction cones at parameter {snap.rho:.12g} "
            f"(nodes {sorted(int(n) for n in state.nodes[rows])}): the rate problem has no solution "
            f"(sliding softens node {worst}: a finer mesh carries less force per node)",
            node=worst,
            event="C",
        ) from None
    hit = []
    for t, slides in zip(rows, sliding):
        node, body = int(state.nodes[t]), int(state.body[t])
        if state.slip_dofs[t] == 0 and slides:
            hit.append(("C", node, body))
        elif state.slip_dofs[t] == 1 and not slides:
            hit.append(("D", node, body))
    return hit
