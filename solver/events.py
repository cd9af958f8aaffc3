"""Event-driven quasi-static frictional contact under displacement control (thesis §4.3).

Rigid fingers translate with given velocities per unit parameter ρ. Each contact node either
sticks (moves with its finger) or slides (stays on the tip surface at an unknown coordinate λ,
its force on the Coulomb cone boundary opposite to its slip). Between events the contact sets and
modes are fixed; the next event is located exactly:

- **A** a free boundary node reaches a fingertip (new contact, sticking at first);
- **B** a contact node's normal force reaches zero (contact breaks);
- **C** a sticking node's force reaches the friction-cone boundary (stick → slip);
- **D** a sliding node's slip rate dλ/dρ reaches zero (slip → stick).

While every contact node sticks the contact displacements, forces and field are affine in ρ, so B
and C have linear roots and A a closed-form quadratic root. With sliding nodes the slip equations
f·(t̂ + sμn̂) = 0 are solved by Newton in λ (continuation in ρ, seeded from the previous sample),
event functions are bracketed on samples of width `step_fraction`·length and refined by Brent.
Events closer than `tie_fraction`·length are processed together in a fixed order (type, finger,
node); transitions that are inconsistent as soon as they are made (a new contact that would pull,
a stuck node whose force leaves the cone at once, a slip that would reverse) cascade at the same ρ.

Invariants, enforced (`check_invariants`, tolerances `INVARIANT_TOLERANCES`): every frame is checked
before it is recorded — normal forces compressive, sticking forces inside their cones, sliding ones
on them and opposing a slip that goes the recorded way, no free boundary node inside a tip, the
contact forces in equilibrium (the 2D free body: Σf = 0 and Σ x×f = 0) — and a violation raises
`ContactInvariantError` instead of producing a result. The initial contact set is made by the same
rules as later events: `initial_state` refuses tips that overlap the undeformed object, and the
start of `advance` settles the zero-length transitions (a touching node that the motion presses
joins, a node that would pull leaves, a stuck node whose force would leave the cone slips).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Literal, Sequence

import numpy as np
from scipy.optimize import brentq
from threadpoolctl import threadpool_limits

from solver.reduced import ContactBlocks, ContactReduction
from solver.tips import TipShape

EventType = Literal["A", "B", "C", "D"]
EVENT_ORDER = {"A": 0, "B": 1, "C": 2, "D": 3}
Velocities = np.ndarray | Callable[["ContactState"], np.ndarray]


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
    violations: finger name → node ids that break it (an empty tuple for the whole-body
    equilibrium, under the finger name ""); finger, nodes: the first entry; parameter: ρ of the state.
    """

    def __init__(self, message: str, invariant: str, violations: dict[str, tuple[int, ...]], parameter: float) -> None:
        super().__init__(message)
        self.invariant = invariant
        self.violations = dict(violations)
        self.finger, self.nodes = next(iter(self.violations.items()), ("", ()))
        self.parameter = parameter


@dataclass(frozen=True)
class InvariantTolerances:
    """Tolerances of the per-frame invariant check, each relative to a scale of the frame.

    F is the frame's force scale (N): its largest contact-force magnitude or, when the engine
    records the frame, the larger of that and the interval's force scale |C|·|v|·length (the forces
    the motion over the whole range would make), so that the round-off forces of a contact that has
    just started are not judged against themselves. L is the object's size (largest extent of its
    rest nodes, m), V the fastest finger's speed (m per unit ρ).

    force: normal forces f_n ≥ −force·F and sticking forces |f_t| ≤ μ f_n + force·F. Events are
        located to 1e-12 of the range, but events within the tie tolerance of `advance` (1e-9 of
        the range) are made together at the earliest: a node that joins up to that much early is
        pulled onto its tip from a gap of that order and starts with a tension of order 1e-9 of
        the force scale (measured: 5.8e-9 on the 32-elements-per-b Hertz run, where two symmetric
        nodes join together). 1e-7 leaves a margin and still catches any physical tension (a tip
        overlapping a 90° V-notch, snapped into contact, made the apex carry −1.0 F).
    cone: sliding forces on their cone, |f_t + s μ f_n| ≤ cone·F, with s the recorded slip sense
        (the friction opposes the slip). The slip Newton accepts residuals up to 1e-8 of its force
        scale when it stagnates at round-off, hence the looser bound.
    slip: a sliding node's slip speed in its recorded sense, s·|∂x/∂λ|·dλ/dρ ≥ −slip·V (event D is
        taken as soon as it would reverse, so it is ≥ 0 in a settled frame).
    penetration: every boundary node not in contact with a tip has gap ≥ −penetration·L to it: the
        engine's own touching tolerance (a node within 1e-9·L of a tip is taken as touching it).
    equilibrium: |Σ f| ≤ equilibrium·F and |Σ (x − x̄) × f| ≤ equilibrium·F·L over all contact
        forces (rest positions x, linear elasticity): the reduced stiffness balances to round-off,
        summed over up to hundreds of contacts.
    """

    force: float = 1e-7
    cone: float = 1e-8
    slip: float = 1e-9
    penetration: float = 1e-9
    equilibrium: float = 1e-8


INVARIANT_TOLERANCES = InvariantTolerances()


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


@dataclass(frozen=True)
class ContactEvent:
    type: EventType
    finger: str
    node: int
    parameter: float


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


def initial_state(problem: ContactProblem, centers: np.ndarray, contacts: Sequence[Sequence[int]]) -> ContactState:
    """Undeformed object touching finger k at the nodes contacts[k], all sticking, no force.

    A tip that overlaps the undeformed object (a boundary node other than its contacts inside it,
    e.g. a round tip at the apex of a concave notch narrower than the tip) is refused with a
    `ContactInvariantError` naming the finger and the nodes. It is not resolved into a contact set:
    a rigid tip cannot reach that position from outside without touching those nodes first, and
    with friction the state it would then reach depends on the path of approach, which the
    placement does not give. Place the tip elsewhere or make it smaller. The nodes that do touch
    (within the engine's tolerance) join or leave by the event rules at the start of `advance`.
    """
    centers = np.asarray(centers, dtype=float)
    if centers.shape != (len(problem.fingers), 2):
        raise ValueError(f"centers must have shape ({len(problem.fingers)}, 2), got {centers.shape}")
    nodes = np.concatenate([np.asarray(c, dtype=np.int64) for c in contacts])
    finger = np.concatenate([np.full(len(c), k) for k, c in enumerate(contacts)]).astype(np.int64)
    for k, tip_finger in enumerate(problem.fingers):
        if tip_finger.bonded:
            continue
        inside, depths = nodes_inside_tip(problem, problem.rest, centers[k], tip_finger.tip, nodes[finger == k])
        if len(inside):
            raise ContactInvariantError(
                f"the tip of {tip_finger.name} overlaps the undeformed object: boundary nodes "
                f"{_node_list(inside)} are inside it (up to {1e3 * depths.max():.3g} mm deep)",
                "penetration",
                {tip_finger.name: tuple(inside.tolist())},
                0.0,
            )
    return ContactState(
        parameter=0.0,
        centers=centers,
        nodes=nodes,
        finger=finger,
        sliding=np.zeros(len(nodes), bool),
        slip_sign=np.zeros(len(nodes)),
        relative=problem.rest[nodes] - centers[finger],
        forces=np.zeros((len(nodes), 2)),
        displacements=np.zeros_like(problem.rest),
    )


# --------------------------------------------------------------------------- one interval


@dataclass(frozen=True, eq=False)
class _Snapshot:
    """Everything at one ρ inside an interval (fixed contact configuration)."""

    rho: float
    coordinates: np.ndarray  # (p,) λ of sliding nodes
    positions: np.ndarray  # (m, 2) contact node positions
    forces: np.ndarray  # (m, 2)
    coordinate_rates: np.ndarray  # (p,) dλ/dρ
    position_rates: np.ndarray  # (m, 2)
    force_rates: np.ndarray  # (m, 2)


class _Interval:
    """The fixed contact configuration between two events, evaluated at any ρ."""

    def __init__(self, problem: ContactProblem, state: ContactState, velocities: np.ndarray) -> None:
        self.problem = problem
        self.state = state
        self.velocities = np.asarray(velocities, dtype=float)
        self.blocks: ContactBlocks = problem.reduction.blocks(state.nodes)
        m = len(state.nodes)
        self.C4 = self.blocks.C.reshape(m, 2, m, 2)
        self.rest = problem.rest[state.nodes]
        self.node_velocity = self.velocities[state.finger]
        self.slide = np.flatnonzero(state.sliding)
        self.stick = np.flatnonzero(~state.sliding)
        fingers = problem.fingers
        self.tips = [fingers[k].tip for k in state.finger]
        self.mu = np.array([fingers[k].mu for k in state.finger])
        self.bonded = np.array([fingers[k].bonded for k in state.finger], dtype=bool)
        # Per finger with a tip: its contact rows, and the positions of its sliding rows in `slide`.
        self.groups = []
        for k, finger in enumerate(fingers):
            rows = np.flatnonzero(state.finger == k)
            if finger.tip is None or len(rows) == 0:
                continue
            sliding_positions = np.flatnonzero(state.finger[self.slide] == k)
            self.groups.append((finger.tip, k, rows, sliding_positions))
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
    def centers(self, rho: float) -> np.ndarray:
        return self.state.centers + self.velocities * (rho - self.state.parameter)

    def positions(self, rho: float, coordinates: np.ndarray) -> np.ndarray:
        centers = self.centers(rho)
        positions = centers[self.state.finger] + self.state.relative
        for tip, k, _, sliding_positions in self.groups:
            if len(sliding_positions):
                positions[self.slide[sliding_positions]] = centers[k] + tip.point(coordinates[sliding_positions])
        return positions

    def forces(self, positions: np.ndarray) -> np.ndarray:
        return (self.blocks.C @ (positions - self.rest).ravel()).reshape(-1, 2)

    def normals_tangents(self, coordinates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(m, 2) outward tip normals and tangents at every contact node (zeros for bonded nodes)."""
        lam = self.stick_coordinates.copy()
        lam[self.slide] = coordinates
        normals = np.zeros((len(lam), 2))
        tangents = np.zeros((len(lam), 2))
        for tip, _, rows, _ in self.groups:
            normals[rows] = tip.normal(lam[rows])
            tangents[rows] = tip.tangent(lam[rows])
        return normals, tangents

    def _sliding_geometry(self, coordinates: np.ndarray):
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
    def _slide_residual_jacobian(self, forces: np.ndarray, coordinates: np.ndarray):
        """Slip equations R_k = f_k·(t̂ + sμn̂) (p,), their Jacobian in λ (p, p), weights and dpoint/dλ."""
        normal, tangent, dpoint, dnormal, dtangent = self._sliding_geometry(coordinates)
        s_mu = (self.slide_sign * self.slide_mu)[:, None]
        weights = tangent + s_mu * normal
        sliding_forces = forces[self.slide]
        residual = np.einsum("ki,ki->k", sliding_forces, weights)
        jacobian = np.einsum("ki,kilj,lj->kl", weights, self.C_slide, dpoint)
        jacobian[np.diag_indices_from(jacobian)] += np.einsum("ki,ki->k", sliding_forces, dtangent + s_mu * dnormal)
        return residual, jacobian, weights, dpoint

    def solve_sliding(self, rho: float, guess: np.ndarray) -> np.ndarray:
        """λ of the sliding nodes at ρ: Newton on f·(t̂ + sμn̂) = 0 from `guess`."""
        coordinates = np.array(guess, dtype=float)
        if len(self.slide) == 0:
            return coordinates
        scale = max(self.force_scale, 1e-300)
        for _ in range(60):
            forces = self.forces(self.positions(rho, coordinates))
            residual, jacobian, _, _ = self._slide_residual_jacobian(forces, coordinates)
            if np.max(np.abs(residual)) <= 1e-11 * scale:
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
                if np.max(np.abs(residual)) <= 1e-8 * scale:
                    return coordinates
                break
        worst = int(self.state.nodes[self.slide[int(np.argmax(np.abs(residual)))]])
        raise NonConvergenceError(f"slip equations did not converge at parameter {rho:.12g} (node {worst})", node=worst, event="slide")

    def snapshot(self, rho: float, guess: np.ndarray) -> _Snapshot:
        """The configuration at ρ, the sliding nodes' λ solved by Newton from `guess`."""
        return self.evaluate(rho, self.solve_sliding(rho, guess))

    def evaluate(self, rho: float, coordinates: np.ndarray) -> _Snapshot:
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
            coordinate_rates = np.linalg.solve(jacobian, -residual_rates)
            position_rates[self.slide] += derivatives * coordinate_rates[:, None]
        force_rates = (self.blocks.C @ position_rates.ravel()).reshape(-1, 2)
        return _Snapshot(rho, coordinates, positions, forces, coordinate_rates, position_rates, force_rates)

    def boundary_displacements(self, contact_displacements: np.ndarray) -> np.ndarray:
        """Displacements (b, 2) of the free boundary nodes for contact displacements (m, 2): linear."""
        delta = np.asarray(contact_displacements).ravel()
        forces = self.blocks.C @ delta
        beta = self.blocks.E.T @ delta
        return (self.boundary_flexibility @ forces + self.boundary_modes @ beta).reshape(-1, 2)

    def free_points(self, snap: _Snapshot) -> tuple[np.ndarray, np.ndarray]:
        """Positions (b, 2) of the free boundary nodes at the snapshot and their rates per unit ρ."""
        points = self.problem.rest[self.free_boundary] + self.boundary_displacements(snap.positions - self.rest)
        return points, self.boundary_displacements(snap.position_rates)

    # -- event functions, dimensionless, positive while the configuration is valid
    def event_values(self, snap: _Snapshot) -> tuple[np.ndarray, list[tuple[EventType, int, int]]]:
        """B: f_n; C: μf_n − |f_t| (per force scale); D: s·slip rate (per size/length); A: gap (per size).

        Labels are (type, node id, finger index).
        """
        normals, tangents = self.normals_tangents(snap.coordinates)
        f_n = np.einsum("ij,ij->i", snap.forces, normals) / self.force_scale
        f_t = np.einsum("ij,ij->i", snap.forces, tangents) / self.force_scale
        values: list[float] = []
        labels: list[tuple[EventType, int, int]] = []
        nodes, fingers = self.state.nodes, self.state.finger
        for t in range(len(nodes)):
            if self.bonded[t]:
                continue
            values.append(f_n[t])
            labels.append(("B", int(nodes[t]), int(fingers[t])))
            if not self.state.sliding[t] and np.isfinite(self.mu[t]):
                values.append(self.mu[t] * f_n[t] - abs(f_t[t]))
                labels.append(("C", int(nodes[t]), int(fingers[t])))
        for k, t in enumerate(self.slide):
            if self.mu[t] > 0:
                speed = np.linalg.norm(self.tips[t].point_derivative(snap.coordinates[k]))
                values.append(self.state.slip_sign[t] * snap.coordinate_rates[k] * speed * self.length / self.size)
                labels.append(("D", int(nodes[t]), int(fingers[t])))
        if len(self.free_boundary):
            points, _ = self.free_points(snap)
            centers = self.centers(snap.rho)
            for k, finger in enumerate(self.problem.fingers):
                if finger.bonded:
                    continue
                values.extend((finger.tip.gap(points - centers[k]) / self.size).tolist())
                labels.extend(("A", int(q), k) for q in self.free_boundary)
        return np.array(values), labels

    def affine_roots(self, snap: _Snapshot, horizon: float) -> list[tuple[float, EventType, int, int]]:
        """Exact next roots (ρ, type, node, finger) when every contact node sticks.

        Contact forces and free-node positions are affine in ρ: B and C have linear roots and A
        the tip's closed-form entry root (a quadratic for a circular tip).
        """
        normals, tangents = self.normals_tangents(snap.coordinates)
        roots: list[tuple[float, EventType, int, int]] = []
        nodes, fingers = self.state.nodes, self.state.finger
        for t in range(len(nodes)):
            if self.bonded[t]:
                continue
            f_n, df_n = snap.forces[t] @ normals[t], snap.force_rates[t] @ normals[t]
            if df_n < 0 and f_n > 0:
                roots.append((-f_n / df_n, "B", int(nodes[t]), int(fingers[t])))
            if np.isfinite(self.mu[t]):
                f_t, df_t = snap.forces[t] @ tangents[t], snap.force_rates[t] @ tangents[t]
                for sign in (1.0, -1.0):
                    g, dg = self.mu[t] * f_n - sign * f_t, self.mu[t] * df_n - sign * df_t
                    if dg < 0 and g > 0:
                        roots.append((-g / dg, "C", int(nodes[t]), int(fingers[t])))
        if len(self.free_boundary):
            points, rates = self.free_points(snap)
            centers = self.centers(snap.rho)
            for k, finger in enumerate(self.problem.fingers):
                if finger.bonded:
                    continue
                entry = finger.tip.entry_parameter(points - centers[k], rates - self.velocities[k])
                for q in np.flatnonzero(entry <= horizon):
                    roots.append((float(entry[q]), "A", int(self.free_boundary[q]), k))
        return [(snap.rho + s, kind, node, finger) for s, kind, node, finger in roots if s <= horizon]


# --------------------------------------------------------------------------- invariants


def _node_list(nodes: np.ndarray) -> str:
    return ", ".join(str(int(node)) for node in nodes)


def object_size(problem: ContactProblem) -> float:
    """L (m): the largest extent of the object's rest nodes, the length scale of the invariants."""
    return float(np.ptp(problem.rest, axis=0).max())


def nodes_inside_tip(
    problem: ContactProblem,
    positions: np.ndarray,
    center: np.ndarray,
    tip: TipShape,
    contacts: np.ndarray,
    tolerances: InvariantTolerances = INVARIANT_TOLERANCES,
) -> tuple[np.ndarray, np.ndarray]:
    """Boundary nodes other than `contacts` that lie inside `tip` centred at `center`, and their depths (m).

    positions: (n, 2) current node positions, m. Inside means a gap below −tolerances.penetration·L.
    """
    candidates = np.setdiff1d(problem.boundary, contacts)
    gap = tip.gap(positions[candidates] - center)
    inside = gap < -tolerances.penetration * object_size(problem)
    return candidates[inside], -gap[inside]


@dataclass(frozen=True, eq=False)
class FrameRates:
    """What the motion at a frame adds to its check: signed slip speeds of the contact nodes,
    s·|∂x/∂λ|·dλ/dρ (m per unit ρ, 0 when sticking), the fastest finger's speed V (m per unit ρ) and
    the interval's force scale (N, see `InvariantTolerances`)."""

    speeds: np.ndarray
    reference: float
    force_scale: float = 0.0


def _slip_rates(interval: _Interval, snap: _Snapshot) -> FrameRates:
    speeds = np.zeros(len(interval.state.nodes))
    for k, t in enumerate(interval.slide):
        if interval.mu[t] > 0:  # a frictionless node may slide either way
            speed = np.linalg.norm(interval.tips[t].point_derivative(snap.coordinates[k]))
            speeds[t] = interval.state.slip_sign[t] * snap.coordinate_rates[k] * speed
    reference = float(np.linalg.norm(interval.velocities, axis=1).max()) if len(interval.velocities) else 0.0
    return FrameRates(speeds, reference, interval.force_scale)


def slip_rates(problem: ContactProblem, state: ContactState, velocities: np.ndarray) -> FrameRates:
    """The slip rates of `state`'s sliding nodes when the fingers move with `velocities` (f, 2), at
    the state's own surface coordinates (the slip equations are not re-solved)."""
    if len(state.nodes) < 2 or not state.sliding.any():
        return FrameRates(np.zeros(len(state.nodes)), float(np.linalg.norm(velocities, axis=1).max()))
    interval = _Interval(problem, state, velocities)
    interval.force_scale = 0.0  # the frame's own forces set the scale
    return _slip_rates(interval, interval.evaluate(state.parameter, interval.start_coordinates))


def check_invariants(
    problem: ContactProblem,
    state: ContactState,
    velocities: np.ndarray | None = None,
    tolerances: InvariantTolerances = INVARIANT_TOLERANCES,
) -> None:
    """Raise `ContactInvariantError` unless `state` is a mechanically valid frame.

    Checked, in this order (the first one broken is reported, with every finger and node breaking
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
    problem: ContactProblem, state: ContactState, rates: FrameRates | None, tolerances: InvariantTolerances = INVARIANT_TOLERANCES
) -> None:
    forces = state.forces
    scale = float(np.linalg.norm(forces, axis=1).max()) if len(forces) else 0.0
    if rates is not None:
        scale = max(scale, rates.force_scale)
    names = [finger.name for finger in problem.fingers]
    checks: dict[str, list[tuple[int, int, float]]] = {"tension": [], "cone": [], "off_cone": [], "slip_direction": [], "penetration": []}
    for t, node in enumerate(state.nodes.tolist()):
        k = int(state.finger[t])
        finger = problem.fingers[k]
        if finger.bonded:
            continue
        coordinate = finger.tip.coordinate(state.relative[t])
        f_n = float(forces[t] @ finger.tip.normal(coordinate))
        f_t = float(forces[t] @ finger.tip.tangent(coordinate))
        if f_n < -tolerances.force * scale:
            checks["tension"].append((k, node, f_n))
        if not np.isfinite(finger.mu):
            continue
        if state.sliding[t]:
            miss = f_t + state.slip_sign[t] * finger.mu * f_n
            if abs(miss) > tolerances.cone * scale:
                checks["off_cone"].append((k, node, miss))
            if rates is not None and rates.speeds[t] < -tolerances.slip * rates.reference:
                checks["slip_direction"].append((k, node, rates.speeds[t]))
        elif abs(f_t) > finger.mu * f_n + tolerances.force * scale:
            checks["cone"].append((k, node, abs(f_t) - finger.mu * f_n))
    positions = problem.rest + state.displacements
    for k, finger in enumerate(problem.fingers):
        if not finger.bonded:
            inside, depths = nodes_inside_tip(problem, positions, state.centers[k], finger.tip, state.nodes[state.finger == k], tolerances)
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


# --------------------------------------------------------------------------- the engine


def check_event_count(events: list, max_events: int) -> None:
    """The progress guarantee of both engines: more than `max_events` events raise NonConvergenceError."""
    if len(events) > max_events:
        last = events[-1]
        raise NonConvergenceError(
            f"more than {max_events} events (last: {last.type} at node {last.node}, parameter {last.parameter:.12g})",
            node=last.node,
            event=last.type,
        )


def advance(
    problem: ContactProblem,
    state: ContactState,
    length: float,
    velocities: Velocities,
    *,
    step_fraction: float = 0.02,
    tie_fraction: float = 1e-9,
    stop: Callable[[ContactState], str | None] | None = None,
    max_events: int = 5000,
    progress: Callable[[float], None] | None = None,
) -> Advance:
    """Translate the fingers by velocities·ρ for ρ over [state.parameter, state.parameter + length].

    velocities: (f, 2) metres per unit ρ, or a callable giving them from the state at the start of
    each interval (Algorithm 1 recomputes the resisting fingers' directions after every event).
    stop: called after every event; a returned string ends the run with that reason.
    progress: called with the fraction of `length` done after every interval (it may raise to cancel).
    Returns the final state, the events, the frames and the work (4.12) done by each finger, J.
    """
    # Many small dense matrices: threaded BLAS only adds synchronisation (10× slower on a
    # loaded 2-core machine), so the engine runs with one BLAS thread.
    with threadpool_limits(limits=1, user_api="blas"):
        return _advance(problem, state, length, velocities, step_fraction, tie_fraction, stop, max_events, progress)


def _advance(problem, state, length, velocities, step_fraction, tie_fraction, stop, max_events, progress) -> Advance:
    if not (np.isfinite(length) and length >= 0):
        raise ValueError(f"length must be finite and >= 0, got {length}")
    if not 0 < step_fraction <= 1:
        raise ValueError(f"step_fraction must be in (0, 1], got {step_fraction}")
    velocity_of = velocities if callable(velocities) else (lambda _state, v=np.asarray(velocities, float): v)
    start_parameter = state.parameter
    end = start_parameter + length
    tolerance = 1e-12 * max(length, 1e-300)
    tie = tie_fraction * max(length, 1e-300)
    events: list[ContactEvent] = []
    _check_frame(problem, state, None)  # the start: no tension, no tip overlapping the object, balanced
    frames = [state]
    frame_events: list[tuple[int, ...]] = [()]
    work = np.zeros(len(problem.fingers))
    frame_work = [work.copy()]
    stopped = None
    rates: FrameRates | None = None  # of `state`, when known

    framed = 0  # events up to this index belong to recorded frames

    def record(current: ContactState, current_rates: FrameRates | None) -> None:
        """Check the frame's invariants (ContactInvariantError if broken), then keep it."""
        nonlocal framed
        _check_frame(problem, current, current_rates)
        frames.append(current)
        frame_events.append(tuple(range(framed, len(events))))
        frame_work.append(work.copy())
        framed = len(events)

    try:
        state, cascade, rates = _settle(problem, state, velocity_of, length)
        events.extend(cascade)
        if cascade:
            record(state, rates)
            if stop is not None:  # the starting cascade may already end the run (a finger sliding from ρ = 0)
                stopped = stop(state)
        while stopped is None and state.parameter < end - tolerance and length > 0:
            if len(state.nodes) < 2:
                stopped = "contact lost"
                break
            rates = None
            interval = _make_interval(problem, state, velocity_of(state), length)
            hit, final, interval_work = _next_event(interval, end, step_fraction * length, tie, tolerance)
            work += interval_work
            state = _state_at(interval, final)
            if progress is not None:
                progress((state.parameter - start_parameter) / length)
            if hit is None:
                rates = _slip_rates(interval, final)
                break
            events.extend(ContactEvent(kind, problem.fingers[finger].name, node, final.rho) for kind, node, finger in hit)
            state = _apply(problem, interval, state, final, hit)
            state, cascade, rates = _settle(problem, state, velocity_of, length)
            events.extend(cascade)
            record(state, rates)
            check_event_count(events, max_events)
            if stop is not None and (reason := stop(state)) is not None:
                stopped = reason
                break
    except AdvanceStopped as reason:
        stopped = str(reason)
    if frames[-1] is not state or framed < len(events):
        record(state, rates)
    return Advance(state, tuple(events), tuple(frames), tuple(frame_events), tuple(frame_work), work, stopped)


def _make_interval(problem, state, velocities, length) -> _Interval:
    interval = _Interval(problem, state, velocities)
    rates_scale = np.abs(interval.blocks.C).max() * max(np.abs(velocities).max(), 1e-300) * length
    interval.force_scale = max(np.abs(state.forces).max() if len(state.forces) else 0.0, rates_scale, 1e-300)
    interval.length = length
    return interval


def _next_event(interval: _Interval, end: float, step: float, tie: float, tolerance: float):
    """Locate the first event in (ρ_l, end]; return (events or None, snapshot there, work per finger)."""
    rho0 = interval.state.parameter
    start = interval.snapshot(rho0, interval.start_coordinates)
    fingers = len(interval.problem.fingers)
    if len(interval.slide) == 0:
        roots = [r for r in interval.affine_roots(start, end - rho0) if r[0] > rho0 + tolerance]
        hit, rho_hit = _earliest(roots, tie)
        rho_stop = rho_hit if hit else end
        final = interval.snapshot(rho_stop, start.coordinates)
        return hit, final, _trapezoid_work(interval, start, final, fingers)
    values0, labels = interval.event_values(start)
    armed = values0 > 1e-9
    work = np.zeros(fingers)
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
                kind, node, finger = labels[index]
                roots.append((root, kind, node, finger))
            hit, rho_hit = _earliest(roots, tie)
            guess = previous.coordinates + previous.coordinate_rates * (rho_hit - previous.rho)
            final = interval.snapshot(rho_hit, guess)
            work += _simpson_work(interval, previous, final, fingers)
            return hit, final, work
        work += _simpson_work(interval, previous, current, fingers)
        armed |= values > 1e-9
        previous, rho = current, rho_next
    return None, previous, work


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
        {(kind, node, finger) for rho, kind, node, finger in roots if rho <= first + tie},
        key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]),
    )
    return together, first


def _trapezoid_work(interval: _Interval, a: _Snapshot, b: _Snapshot, fingers: int) -> np.ndarray:
    """Σ_t ∫ f_t·dδ_t per finger; exact for an affine interval (eq. 4.12)."""
    per_node = 0.5 * np.einsum("ij,ij->i", a.forces + b.forces, b.positions - a.positions)
    return np.bincount(interval.state.finger, weights=per_node, minlength=fingers)


def _simpson_work(interval: _Interval, a: _Snapshot, b: _Snapshot, fingers: int) -> np.ndarray:
    mid_rho = 0.5 * (a.rho + b.rho)
    mid = interval.snapshot(mid_rho, a.coordinates + a.coordinate_rates * (mid_rho - a.rho))
    power = [np.einsum("ij,ij->i", s.forces, s.position_rates) for s in (a, mid, b)]
    per_node = (b.rho - a.rho) / 6.0 * (power[0] + 4.0 * power[1] + power[2])
    return np.bincount(interval.state.finger, weights=per_node, minlength=fingers)


def _state_at(interval: _Interval, snap: _Snapshot) -> ContactState:
    state = interval.state
    relative = snap.positions - interval.centers(snap.rho)[state.finger]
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


def _apply(problem: ContactProblem, interval: _Interval, state: ContactState, snap: _Snapshot, hit) -> ContactState:
    """Make the transitions of simultaneous events; the field is continuous across them."""
    nodes, finger = list(state.nodes), list(state.finger)
    sliding, sign, relative = list(state.sliding), list(state.slip_sign), list(state.relative)
    forces = list(state.forces)
    normals, tangents = interval.normals_tangents(snap.coordinates)
    remove = set()
    for kind, node, _ in hit:
        if kind == "A":
            continue
        t = nodes.index(node)
        if kind == "B":
            remove.add(t)
        elif kind == "C":
            # The node slips against its tangential force; a new contact has none yet, so its rate decides.
            f_t = snap.forces[t] @ tangents[t]
            pull = f_t if abs(f_t) > 1e-12 * interval.force_scale else snap.force_rates[t] @ tangents[t]
            sliding[t] = True
            sign[t] = -1.0 if pull >= 0 else 1.0
        elif kind == "D":
            sliding[t] = False
            sign[t] = 0.0
    for kind, node, k in hit:
        if kind == "A":
            tip = problem.fingers[k].tip
            point = problem.rest[node] + state.displacements[node]
            nodes.append(node)
            finger.append(k)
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
            finger=np.array([finger[t] for t in keep], dtype=np.int64),
            sliding=np.array([sliding[t] for t in keep], dtype=bool),
            slip_sign=np.array([sign[t] for t in keep], dtype=float),
            relative=np.array([relative[t] for t in keep]).reshape(-1, 2),
            forces=np.array([forces[t] for t in keep]).reshape(-1, 2),
        ),
    )


def _recompute(problem: ContactProblem, force_scale: float, state: ContactState) -> ContactState:
    """Forces and field of a state whose contact configuration just changed (same ρ, same positions).

    force_scale (N) sets the slip equations' tolerance: forces below 1e-11 of it are round-off.
    """
    if len(state.nodes) < 2:
        return state
    interval = _Interval(problem, state, np.zeros_like(state.centers))
    interval.force_scale = force_scale
    snap = interval.snapshot(state.parameter, interval.start_coordinates)
    return _state_at(interval, snap)


def _settle(problem, state, velocity_of, length, max_rounds: int | None = None):
    """Cascade the zero-length transitions a new configuration needs at once.

    Returns (state, events, slip rates of the settled state or None when it has fewer than two contacts).
    """
    events: list[ContactEvent] = []
    rounds = max_rounds or 4 * (len(state.nodes) + 5)
    seen: dict[tuple[str, int], int] = {}
    for _ in range(rounds):
        if len(state.nodes) < 2:
            return state, events, None
        interval = _make_interval(problem, state, velocity_of(state), length)
        snap = interval.snapshot(state.parameter, interval.start_coordinates)
        hit = _immediate(interval, snap)
        if not hit:
            return state, events, _slip_rates(interval, snap)
        for kind, node, finger in hit:
            key = (kind, node)
            seen[key] = seen.get(key, 0) + 1
            if seen[key] > 2:
                raise NonConvergenceError(
                    f"event {kind} at node {node} repeats without progress at parameter {state.parameter:.12g}",
                    node=node,
                    event=kind,
                )
            events.append(ContactEvent(kind, problem.fingers[finger].name, node, state.parameter))
        state = _apply(problem, interval, state, snap, hit)
    raise NonConvergenceError(f"zero-length events do not settle at parameter {state.parameter:.12g}")


def _immediate(interval: _Interval, snap: _Snapshot):
    """Transitions inconsistent from the start: value at its limit and moving the wrong way."""
    normals, tangents = interval.normals_tangents(snap.coordinates)
    scale = interval.force_scale
    hit = []
    for t in range(len(interval.state.nodes)):
        if interval.bonded[t]:
            continue
        node, finger = int(interval.state.nodes[t]), int(interval.state.finger[t])
        f_n, df_n = snap.forces[t] @ normals[t], snap.force_rates[t] @ normals[t]
        if f_n <= 1e-9 * scale and df_n < 0:
            hit.append(("B", node, finger))
            continue
        if not interval.state.sliding[t] and np.isfinite(interval.mu[t]):
            f_t, df_t = snap.forces[t] @ tangents[t], snap.force_rates[t] @ tangents[t]
            g = interval.mu[t] * f_n - abs(f_t)
            dg = interval.mu[t] * df_n - (np.sign(f_t) * df_t if abs(f_t) > 1e-12 * scale else abs(df_t))
            if g <= 1e-9 * scale and dg < 0:
                hit.append(("C", node, finger))
    for k, t in enumerate(interval.slide):
        if interval.mu[t] > 0 and interval.state.slip_sign[t] * snap.coordinate_rates[k] < 0:
            hit.append(("D", int(interval.state.nodes[t]), int(interval.state.finger[t])))
    if len(interval.free_boundary):
        points, rates = interval.free_points(snap)
        centers = interval.centers(snap.rho)
        for k, finger in enumerate(interval.problem.fingers):
            if finger.bonded:
                continue
            relative = points - centers[k]
            gap = finger.tip.gap(relative)
            gap_rate = finger.tip.gap_rate(relative, rates - interval.velocities[k])
            touching = np.flatnonzero((gap <= 1e-9 * interval.size) & (gap_rate < 0))
            hit.extend(("A", int(interval.free_boundary[q]), k) for q in touching)
    return sorted(hit, key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]))
