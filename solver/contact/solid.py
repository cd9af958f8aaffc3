"""Event-driven quasi-static frictional contact of a solid under gravity (thesis §5.4.1–5.4.2).

The 3D counterpart of `solver.contact.planar` (same structure: intervals of fixed contact configuration,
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
tangential force at its end) by Newton with the analytic Jacobian of `solver.contact.slip.slip_system`.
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
`solver.contact.modes`) instead of flipping them one at a time, which can cycle. A contact set
that no longer fixes the rigid motions (fewer than three non-collinear nodes, Theorem 5.3.1) ends
the run with `stopped` = "underconstrained ...".

Cost (docs/benchmarks/pickup.md): the blocks of a contact set are updated from the previous
set's (`ContactReduction.blocks`); free nodes move by K⁺ f̄ + λD + Q b, evaluated for the nodes
within `TOLERANCES.watch_margin` of a body inside an interval and for every candidate once per event time
(an interval that missed one is redone with it watched); the (n, 3) field of a state is deferred
(`DeferredField`) and the frames' fields are evaluated together at the end of a run.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]  # threadpoolctl has no type information

from solver.arrays import FloatArray, IntArray
from solver.contact.configuration import _Configurations
from solver.contact.engine import ContactEvent, NonConvergenceError, RunEnded, Step, make_phase, run_events
from solver.contact.fields import DeferredField, evaluate_fields
from solver.contact.solid_events import _next_event, _NoContinuation
from solver.contact.solid_frames import _all_watched, _check_progress, _nearest_gaps, _unwatched, check_frame
from solver.contact.solid_interval import _Interval, _Snapshot, _state_at
from solver.contact.solid_settle import SolidRun, _apply, _make_interval, _recompute, _rewatch, _settle, _step_through
from solver.contact.solid_state import SolidAdvance, SolidProblem, SolidState, _Underconstrained
from solver.contact.tolerances import TOLERANCES


def initial_solid_state(
    problem: SolidProblem,
    centers: FloatArray,
    contacts: Sequence[Sequence[int]],
    displacements: FloatArray | None = None,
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


def slip_opposition(problem: SolidProblem, state: SolidState) -> FloatArray:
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
    negligible = (size <= TOLERANCES.at_limit * (np.abs(state.forces).max() if len(state.forces) else 0.0)) | (speed <= TOLERANCES.at_limit)
    cosine = -np.einsum("ij,ij->i", tangential, velocities) / np.maximum(size * speed, TOLERANCES.scale_floor)
    return np.where(negligible, 1.0, cosine)


def advance_solid(
    problem: SolidProblem,
    state: SolidState,
    length: float,
    velocities: FloatArray,
    *,
    load_rate: float = 0.0,
    step_fraction: float = 0.02,
    tie_fraction: float = TOLERANCES.tie,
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
    if not np.isfinite(load_rate):
        raise ValueError(f"load_rate must be finite, got {load_rate}")
    phase = make_phase(state.parameter, length, step_fraction, tie_fraction)
    model = _SolidModel(SolidRun(problem, _Configurations(problem), velocities, float(load_rate), phase))
    with threadpool_limits(limits=1, user_api="blas"):
        run = run_events(model, state, phase, stop=stop, max_events=max_events, progress=progress)
    return SolidAdvance(run.state, run.events, run.frames, run.frame_events, run.stopped)


class _SolidModel:
    """The solid engine as an interval model of `run_events`. Between event times it keeps the watch
    set (free candidates looked at for event A inside an interval), the interval from the last state
    and its start snapshot, and the events so far (a cascade that repeats at one instant is refused)."""

    def __init__(self, run: SolidRun) -> None:
        self.run = run
        problem = run.problem
        size = float(np.ptp(problem.rest, axis=0).max())
        self.margin = np.inf if len(problem.candidates) <= TOLERANCES.watch_all else TOLERANCES.watch_margin * size
        self.watch = problem.candidates[:0]
        self.interval: _Interval | None = None
        self.start: _Snapshot | None = None
        self.history: list[ContactEvent] = []

    def parameter(self, state: SolidState) -> float:
        return state.parameter

    def begin(self, state: SolidState) -> Step[SolidState]:
        problem = self.run.problem
        free = np.setdiff1d(problem.candidates, state.nodes)
        self.watch = free[_nearest_gaps(problem, free, problem.rest[free] + state.displacements[free], state.centers) < self.margin]
        try:
            settled, cascade, _, (self.watch, self.interval, self.start) = self._settle(state, self.watch)
        except _Underconstrained as error:
            raise RunEnded(f"underconstrained: {error}", state) from None
        check_frame(problem, settled, self.interval, self.start)
        self.history.extend(cascade)
        return Step(settled, tuple(cascade))

    def step(self, state: SolidState) -> Step[SolidState]:
        try:
            while True:
                outcome = self._try_step(state)
                if outcome is not None:
                    return outcome
        except _Underconstrained as error:
            raise RunEnded(f"underconstrained: {error}", state) from None

    def _try_step(self, state: SolidState) -> Step[SolidState] | None:
        """One attempt at the next event time from `state`; None when an unwatched node entered a body
        on the way (the watch set has grown by it and the attempt must be redone)."""
        run, phase = self.run, self.run.phase
        problem, interval, start = run.problem, self.interval, self.start
        assert interval is not None and start is not None  # kept from `begin` on
        stall = None
        try:
            hit, final = _next_event(interval, start, phase.end, phase.step, phase.tie, phase.located)
        except _NoContinuation as error:  # stepped through from where the sliders' path stops
            stall, hit, final = error, [], error.snapshot
        if hit is None:
            missed = self.watch[:0] if _all_watched(problem, state, self.watch) else _unwatched(interval, final, self.watch, self.margin)[0]
            if len(missed):  # an unwatched node entered a body before the end: redo with it watched
                self.watch, self.interval, self.start = _rewatch(run, state, self.watch, missed)
                return None
            state = _state_at(interval, final)
            check_frame(problem, state, interval, final)
            return Step(state, (), end=True)
        applied = _apply(problem, interval, _state_at(interval, final), final, hit)
        released = np.setdiff1d(state.nodes, applied.nodes)  # watched from now on
        watch = np.union1d(self.watch, released)
        located = tuple(ContactEvent(kind, problem.bodies[body].name, node, final.rho) for kind, node, body in hit)
        try:
            try:
                if stall is not None:
                    raise stall.error
                after, cascade, missed, settled_interval = self._settle(applied, watch, frozenset(released.tolist()))
                made = located + tuple(cascade)
                if not len(missed):
                    _check_progress([*self.history, *made], len(self.history), phase.tie)
            except NonConvergenceError as error:
                stepped, cascade = _step_through(run, applied, watch, min(phase.step, phase.end - applied.parameter), error)
                after, settled, missed, settled_interval = self._settle(stepped, watch)
                made = located + tuple(cascade) + tuple(settled)
        except _Underconstrained as error:
            # The run ends on the configuration these events made (its field: the one at the events).
            raise RunEnded(f"underconstrained: {error}", applied, located) from None
        if len(missed):
            self.watch, self.interval, self.start = _rewatch(run, state, self.watch, missed)
            return None
        self.watch, self.interval, self.start = settled_interval
        check_frame(problem, after, self.interval, self.start)
        self.history.extend(made)
        return Step(after, made)

    def _settle(
        self, state: SolidState, watch: IntArray, released: frozenset[int] = frozenset()
    ) -> tuple[SolidState, list[ContactEvent], IntArray, tuple[IntArray, _Interval, _Snapshot]]:
        """Settle `state` (`released`: the nodes its events just released) and keep the interval from
        it; then every free candidate is checked: one inside a body (its A event was missed: not
        watched) is returned in `missed`, the watch set grows by those within the margin.
        Returns (settled state, its cascade, missed, (watch, interval, start snapshot) from it)."""
        run = self.run
        settled, cascade, watch, interval, start = _settle(run, state, watch, released)
        missed = watch[:0]
        if not _all_watched(run.problem, settled, watch):
            missed, near = _unwatched(interval, start, watch, self.margin)
            if len(near):
                watch = np.union1d(watch, near)
                interval = _make_interval(run, settled, watch)
                start = interval.snapshot(settled.parameter)
        return settled, cascade, missed, (watch, interval, start)

    def frame(self, state: SolidState) -> None:
        """Nothing: the model checks each frame where it has the frame's interval and snapshot."""

    def finish(self, frames: Sequence[SolidState]) -> None:
        evaluate_fields([s.displacement_field for s in frames if isinstance(s.displacement_field, DeferredField)])
