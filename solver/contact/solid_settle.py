"""The solid engine's transitions at an event time: apply, settle the zero-length cascade, step through folds."""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import Sequence

from dataclasses import dataclass

import numpy as np

from solver.arrays import FloatArray, IntArray
from solver.contact.configuration import _Configurations
from solver.contact.engine import ContactEvent, EVENT_ORDER, EventLabel, NonConvergenceError, Phase
from solver.contact.modes import _friction_modes
from solver.contact.solid_interval import _Interval, _Snapshot, _state_at
from solver.contact.solid_state import SolidProblem, SolidState, _Underconstrained
from solver.contact.tolerances import SOLID_INVARIANTS, TOLERANCES
from solver.reduced import ContactReduction

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class SolidRun:
    """What every interval of one `advance_solid` call shares: the problem, its configuration cache,
    the bodies' velocities (b, 3) in metres per unit ρ, the load factor's rate per unit ρ, the phase."""

    problem: SolidProblem
    configurations: _Configurations
    velocities: FloatArray
    load_rate: float
    phase: Phase


def _apply(problem: SolidProblem, interval: _Interval, state: SolidState, snap: _Snapshot | None, hit: Sequence[EventLabel]) -> SolidState:
    """Make the transitions of simultaneous events at `state` (= the snapshot's, None when no event is an A);
    forces are settled by `_settle`."""
    nodes, body = list(state.nodes), list(state.body)
    dofs, basis, relative = list(state.slip_dofs), list(state.slip_basis), list(state.relative)
    forces = list(state.forces)
    remove: set[int] = set()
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
        assert snap is not None  # A events come with the snapshot they were found at
        _prefetch_columns(interval, snap, joining)
    for kind, node, k in hit:
        if kind == "A":
            assert snap is not None  # as above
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
        red.cache_columns(new[: 3 * (len(joining) + TOLERANCES.prefetch_nodes)])


def _recompute(problem: SolidProblem, force_scale: float, state: SolidState) -> SolidState:
    """Forces and field of a state whose contact configuration just changed (same ρ, same positions)."""
    try:
        interval = _Interval(problem, state, np.zeros_like(state.centers), 0.0)
    except _Underconstrained:
        return state
    load_scale = np.abs(interval.load_forces).max() * state.load_factor
    interval.force_scale = max(force_scale, load_scale, TOLERANCES.scale_floor)
    return _state_at(interval, interval.snapshot(state.parameter))


def _settle(
    run: SolidRun, state: SolidState, watch: IntArray, released: frozenset[int] = frozenset(), max_rounds: int | None = None
) -> tuple[SolidState, list[ContactEvent], IntArray, _Interval, _Snapshot]:
    """Cascade the zero-length transitions a new configuration needs at once.

    released: nodes the events that led here released. Returns (settled state with forces and
    field, events, the watch set with the nodes released, the interval from the settled state,
    its start snapshot).
    """
    events: list[ContactEvent] = []
    rounds = max_rounds or 4 * (len(state.nodes) + 5)
    seen: dict[tuple[str, int], int] = {}
    for _ in range(rounds):
        interval = _make_interval(run, state, watch)
        snap = interval.snapshot(state.parameter)
        hit = _immediate(interval, snap, released | {node for kind, node in seen if kind == "B"})
        if not hit:
            # The interval stays valid from the settled state: its slip coordinates start where the
            # state's nodes were before any zero-length slip.
            return _state_at(interval, snap), events, watch, interval, snap
        for kind, node, body in hit:
            key = (kind, node)
            seen[key] = seen.get(key, 0) + 1
            if seen[key] > TOLERANCES.max_repeats:
                raise NonConvergenceError(
                    f"event {kind} at node {node} repeats without progress at parameter {state.parameter:.12g}",
                    node=node,
                    event=kind,
                )
            events.append(ContactEvent(kind, run.problem.bodies[body].name, node, state.parameter))
        letting_go = [node for kind, node, _ in hit if kind == "B"]
        if letting_go:
            watch = np.union1d(watch, letting_go)
        state = _apply(run.problem, interval, _state_at(interval, snap), snap, hit)
    raise NonConvergenceError(f"zero-length events do not settle at parameter {state.parameter:.12g}")


def _step_through(
    run: SolidRun, state: SolidState, watch: IntArray, max_step: float, error: NonConvergenceError
) -> tuple[SolidState, list[ContactEvent]]:
    """One backward-Euler step past an instant where the rate problem has no continuation (a fold of
    the sliding path, where a slider softens as it slides: stick and slip alternate, or the slip
    equations have no solution at zero length; `error` says which). Returns the state at ρ + h and
    the stick/slip transitions made at ρ for the step (`_implicit_step`); raises `error` if no
    step up to `max_step` (at most to the end of the phase) solves."""
    h = min(TOLERANCES.implicit_step * run.phase.length, max_step)
    while h > 0:
        try:
            stepped, events = _implicit_step(run, state, watch, h)
        except NonConvergenceError:
            if h >= max_step:
                break
            h = min(4.0 * h, max_step)
            continue
        log.debug("stepped through parameter %.12g by %.3g (%s)", state.parameter, h, error)
        return stepped, events
    raise error


def _implicit_step(run: SolidRun, state: SolidState, watch: IntArray, h: float) -> tuple[SolidState, list[ContactEvent]]:
    """The step from `state` (at ρ) to ρ + h with its stick/slip modes found by an active set on the
    step's end: a sticking node whose force ends outside its cone slides for the step, a slider
    whose step runs against its friction (γ < 0) sticks, until the modes repeat or hold."""
    events: list[ContactEvent]
    seen: set[bytes]
    current, events, seen = state, [], set()
    rho = state.parameter + h
    while True:
        interval = _make_interval(run, current, watch)
        _, slips, _, (_, normals, _, _, forces) = interval.solve_sliding(rho, None)
        f_n = np.einsum("ij,ij->i", forces, normals)
        size = np.linalg.norm(forces - f_n[:, None] * normals, axis=1)
        dofs = current.slip_dofs
        slide = (dofs == 0) & (interval.mu > 0) & (size > interval.mu * f_n + TOLERANCES.arm_level * interval.force_scale)
        stick = (dofs == 1) & (slips < -TOLERANCES.arm_level)
        hit: list[EventLabel] = [("C", int(current.nodes[t]), int(current.body[t])) for t in np.flatnonzero(slide)]
        hit += [("D", int(current.nodes[t]), int(current.body[t])) for t in np.flatnonzero(stick)]
        if not hit:
            return _state_at(interval, interval.snapshot(rho)), events
        seen.add(dofs.tobytes())
        current = _apply(run.problem, interval, current, None, hit)
        if current.slip_dofs.tobytes() in seen:
            raise NonConvergenceError(f"the stick/slip modes of an implicit step from parameter {state.parameter:.12g} cycle")
        events.extend(ContactEvent(kind, run.problem.bodies[body].name, node, state.parameter) for kind, node, body in hit)


def _immediate(interval: _Interval, snap: _Snapshot, released: frozenset[int] = frozenset()) -> list[EventLabel]:
    """Transitions inconsistent from the start: value at its limit and moving the wrong way.

    released: nodes released (B) earlier in this cascade.
    Contact changes (B, A) and the unconditional friction one (a sticking force outside its cone:
    C) come first. Only then, if a sticking node on its cone would leave it or a slip would
    reverse, the stick/slip modes of every node on its cone are chosen together
    (`_friction_modes`): flipping them one at a time can cycle. A rate counts as moving the wrong
    way only beyond TOLERANCES.rate (its change over the phase against its scale): a rate that is
    zero but for round-off (as every slip rate while the solid is carried rigidly) decides nothing.
    """
    scale = interval.force_scale
    at_limit = TOLERANCES.at_limit * scale
    force_rate_tolerance = TOLERANCES.rate * scale / interval.length
    gap_rate_tolerance = TOLERANCES.rate * interval.size / interval.length
    nodes, bodies = interval.state.nodes, interval.state.body
    f_n = np.einsum("ij,ij->i", snap.forces, snap.normals)
    df_n = np.einsum("ij,ij->i", snap.force_rates, snap.normals)
    release = (f_n <= at_limit) & ((df_n < -force_rate_tolerance) | (f_n < -at_limit))
    tangential = snap.forces - f_n[:, None] * snap.normals
    tangential_rate = snap.force_rates - df_n[:, None] * snap.normals
    size = np.linalg.norm(tangential, axis=1)
    g = interval.mu * f_n - size
    along = np.einsum("ij,ij->i", tangential, tangential_rate) / np.maximum(size, TOLERANCES.scale_floor)
    dg = interval.mu * df_n - np.where(size > TOLERANCES.direction * scale, along, np.linalg.norm(tangential_rate, axis=1))
    # A sticking node at the cone's apex (f = 0) whose force would leave the cone sideways, or that
    # was released earlier in this cascade and came back, slides before it is released: held in
    # all three directions it may pull, sliding it may not (neither free nor sticking is consistent).
    returned = np.isin(nodes, list(released)) & (interval.mu > 0)
    apex = release & (interval.state.slip_dofs == 0) & (np.abs(f_n) <= at_limit)
    apex_slip = apex & (((size <= at_limit) & (dg < -force_rate_tolerance)) | returned)
    # A slider at the apex that came back the same way keeps sliding (with its force at the apex):
    # released it penetrates, sticking it leaves its cone, and releasing it again would cycle.
    grazing = release & returned & (interval.state.slip_dofs == 1) & (np.abs(f_n) <= at_limit)
    release &= ~(apex_slip | grazing)
    sticking = ~release & (interval.state.slip_dofs == 0)
    outside = sticking & (g < -at_limit)
    on_cone = sticking & ~outside & (g <= at_limit)
    hit: list[EventLabel] = [("B", int(nodes[t]), int(bodies[t])) for t in np.flatnonzero(release)]
    hit.extend(("C", int(nodes[t]), int(bodies[t])) for t in np.flatnonzero(outside))
    reversing = snap.slip_rates[interval.frictional] * interval.length < -TOLERANCES.rate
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
            # A event of the next interval takes it back once it is TOLERANCES.arm_level inside).
            just_released = np.isin(interval.free, list(released))
            inside = gap < np.where(just_released, -SOLID_INVARIANTS.penetration, -TOLERANCES.at_limit) * interval.size
            reaching = (gap <= TOLERANCES.at_limit * interval.size) & (gap_rate < -gap_rate_tolerance) & ~just_released
            touching = np.flatnonzero(inside | reaching)
            hit.extend(("A", int(interval.free[q]), k) for q in touching)
    if not hit and (np.any(on_cone & (dg < -force_rate_tolerance)) or np.any(reversing)):
        hit = _friction_modes(interval, snap, np.flatnonzero(on_cone))
    return sorted(hit, key=lambda item: (EVENT_ORDER[item[0]], item[2], item[1]))


def _make_interval(run: SolidRun, state: SolidState, watch: IntArray) -> _Interval:
    """The interval from `state`, A events looked for among `watch`, with the run's scales."""
    velocities, load_rate, length = run.velocities, run.load_rate, run.phase.length
    interval = _Interval(run.problem, state, velocities, load_rate, run.configurations.get(state.nodes, watch))
    rate_scale = np.abs(interval.blocks.C).max() * np.abs(velocities).max() * length
    load_scale = np.abs(interval.load_forces).max() * max(abs(load_rate) * length, state.load_factor)
    current = np.abs(state.forces).max() if len(state.forces) else 0.0
    interval.force_scale = max(current, rate_scale, load_scale, TOLERANCES.scale_floor)
    interval.length = length if length > 0 else 1.0
    return interval


def _rewatch(run: SolidRun, state: SolidState, watch: IntArray, missed: IntArray) -> tuple[IntArray, _Interval, _Snapshot]:
    """The interval from `state` again, watching the `missed` nodes too; (watch, interval, start snapshot)."""
    watch = np.union1d(watch, missed)
    log.debug("redoing the interval from parameter %.12g watching nodes %s", state.parameter, missed.tolist())
    interval = _make_interval(run, state, watch)
    return watch, interval, interval.snapshot(state.parameter)
