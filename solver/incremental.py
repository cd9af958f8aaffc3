"""Brute-force reference for the event engine: small fixed increments with an active-set check.

The slow, literal alternative to `solver.contact.planar.advance`: the fingers move by fixed increments;
after each one, contact modes are corrected until no constraint is violated — a penetrating
free node is added (sticking, projected onto the tip), a pulling node released, a stuck node whose
force left the friction cone set sliding, a slide that reversed stuck. Events are never located,
so their parameters carry an error of one increment; it exists to check the event engine
(same contact sets and modes, forces within a small tolerance when the increments are small).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.typing as npt

from solver.contact.engine import NonConvergenceError
from solver.contact.planar_interval import _Interval, _Snapshot, _state_at
from solver.contact.planar_state import ContactProblem, ContactState


def incremental_advance(
    problem: ContactProblem,
    state: ContactState,
    length: float,
    velocities: npt.NDArray[np.float64],
    increments: int = 2000,
    max_corrections: int = 60,
) -> ContactState:
    """Advance `state` by `length` in `increments` equal steps with constant `velocities` (f, 2)."""
    velocities = np.asarray(velocities, dtype=float)
    step = length / increments
    size = float(np.ptp(problem.rest, axis=0).max())
    for _ in range(increments):
        state = _increment(problem, state, velocities, step, size, max_corrections)
    return state


def _increment(
    problem: ContactProblem, state: ContactState, velocities: npt.NDArray[np.float64], step: float, size: float, max_corrections: int
) -> ContactState:
    trial = state
    for _ in range(max_corrections):
        interval = _Interval(problem, trial, velocities)
        interval.force_scale = max(
            np.abs(trial.forces).max() if len(trial.forces) else 0.0,
            np.abs(interval.blocks.C).max() * np.abs(velocities).max() * step,
        )
        rho = trial.parameter + step
        snap = interval.snapshot(rho, interval.start_coordinates)
        corrected = _correct(problem, interval, trial, snap, size)
        if corrected is None:
            return _state_at(interval, snap)
        trial = corrected
    raise NonConvergenceError(f"active set did not settle in {max_corrections} corrections at {state.parameter:.6g}")


def _correct(problem: ContactProblem, interval: _Interval, state: ContactState, snap: _Snapshot, size: float) -> ContactState | None:
    """The configuration at the increment's start corrected for violations seen at its end, or None."""
    normals, tangents = interval.normals_tangents(snap.coordinates)
    f_n = np.einsum("ij,ij->i", snap.forces, normals)
    f_t = np.einsum("ij,ij->i", snap.forces, tangents)
    tolerance = 1e-10 * interval.force_scale
    keep = np.ones(len(state.nodes), bool)
    sliding, sign, relative = state.sliding.copy(), state.slip_sign.copy(), state.relative.copy()
    changed = False
    for t in range(len(state.nodes)):
        if interval.bonded[t]:
            continue
        if f_n[t] < -tolerance:
            keep[t], changed = False, True
        elif not sliding[t] and abs(f_t[t]) > interval.mu[t] * f_n[t] + tolerance:
            sliding[t], sign[t], changed = True, -np.sign(f_t[t]), True
    for k, row in enumerate(interval.slide):
        if keep[row] and interval.mu[row] > 0 and sign[row] * (snap.coordinates[k] - interval.start_coordinates[k]) < 0:
            sliding[row], sign[row], changed = False, 0.0, True
    added_nodes, added_fingers, added_relative = [], [], []
    if len(interval.free_boundary):
        points, _ = interval.free_points(snap)
        centers = interval.centers(snap.rho)
        for k, finger in enumerate(problem.bodies):
            if finger.shape is None:  # bonded
                continue
            gaps = finger.shape.gap(points - centers[k])
            for q in np.flatnonzero(gaps < -1e-12 * size):
                added_nodes.append(int(interval.free_boundary[q]))
                added_fingers.append(k)
                added_relative.append(finger.shape.project(points[q] - centers[k]))
                changed = True
    if not changed:
        return None
    return replace(
        state,
        nodes=np.concatenate([state.nodes[keep], np.array(added_nodes, dtype=np.int64)]),
        body=np.concatenate([state.body[keep], np.array(added_fingers, dtype=np.int64)]),
        sliding=np.concatenate([sliding[keep], np.zeros(len(added_nodes), bool)]),
        slip_sign=np.concatenate([sign[keep], np.zeros(len(added_nodes))]),
        relative=np.vstack([relative[keep], np.array(added_relative).reshape(-1, 2)]),
        forces=np.vstack([state.forces[keep], np.zeros((len(added_nodes), 2))]),
    )
