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

from typing import Callable, Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from solver.contact.configuration import _Configurations
from solver.contact.engine import AdvanceStopped, NonConvergenceError, check_event_count
from solver.contact.fields import DeferredField, evaluate_fields
from solver.contact.solid_events import _next_event, _NoContinuation
from solver.contact.solid_frames import _all_watched, _check_progress, _nearest_gaps, _unwatched, check_frame
from solver.contact.solid_interval import _state_at
from solver.contact.solid_settle import _apply, _make_interval, _recompute, _rewatch, _settle, _step_through
from solver.contact.solid_state import ContactEvent, SolidAdvance, SolidProblem, SolidState, _Underconstrained
from solver.contact.tolerances import WATCH_ALL, WATCH_MARGIN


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
    events: list[ContactEvent] = []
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
            hit_events = [ContactEvent(kind, problem.bodies[body].name, node, final.rho) for kind, node, body in hit]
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


def _evaluate_states(states: Sequence[SolidState], batch: int = 64) -> None:
    """Evaluate the deferred fields of `states` in blocks of `batch` (bounded temporary memory)."""
    pending = [s for s in dict.fromkeys(states) if isinstance(s.displacement_field, DeferredField)]
    for start in range(0, len(pending), batch):
        group = pending[start : start + batch]
        for state, array in zip(group, evaluate_fields([s.displacement_field for s in group])):
            object.__setattr__(state, "displacement_field", array)
