"""Locating the solid engine's next event: sampled brackets, Newton on analytic derivatives, Brent."""

from __future__ import annotations

import numpy as np

from solver.arrays import FloatArray, IntArray
from solver.contact.engine import EVENT_ORDER, EventLabel, NonConvergenceError, _earliest, _root
from solver.contact.solid_interval import _Interval, _Snapshot
from solver.contact.tolerances import TOLERANCES


def _next_event(
    interval: _Interval, start: _Snapshot, end: float, step: float, tie: float, tolerance: float
) -> tuple[list[EventLabel] | None, _Snapshot]:
    """Locate the first event in (ρ_l, end] from the snapshot at the interval's start; return (events or None, snapshot there)."""
    rho0 = interval.state.parameter
    if len(interval.slide) == 0:
        roots = [r for r in interval.affine_roots(start, end - rho0) if r[0] > rho0 + tolerance]
        hit, rho_hit = _earliest(roots, tie)
        final = interval.snapshot(rho_hit if hit and rho_hit is not None else end)
        return hit, final
    values0 = interval.event_values(start)
    armed = values0 > TOLERANCES.arm_level
    # An unarmed function is located where it falls TOLERANCES.arm_level below its start (or below zero).
    level = np.where(armed, 0.0, TOLERANCES.arm_level + np.maximum(-values0, 0.0))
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
            apex = [t for t in interval.slide if f_n[t] <= TOLERANCES.apex_break]
            if not apex:
                raise _NoContinuation(current, failure)
            nodes, bodies = interval.state.nodes, interval.state.body
            return [("B", int(nodes[t]), int(bodies[t])) for t in apex], current
        if len(crossed):
            try:
                return _first_crossing(interval, previous, previous_values + level, current, values + level, crossed, level, tie, tolerance)
            except NonConvergenceError as error:
                raise _NoContinuation(previous, error) from None
        level[values > TOLERANCES.arm_level] = 0.0
        previous, previous_values, rho = current, values, rho_next
    return None, previous


def _first_crossing(
    interval: _Interval,
    left: _Snapshot,
    left_values: FloatArray,
    right: _Snapshot,
    right_values: FloatArray,
    crossed: IntArray,
    level: FloatArray,
    tie: float,
    tolerance: float,
) -> tuple[list[EventLabel], _Snapshot]:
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
) -> tuple[float, _Snapshot]:
    """Root (ρ, snapshot there) of event function `index` plus `level`, positive at `left` and ≤ 0 at `right`.

    Newton on the analytic derivative of the event function along the sliders' step from the left
    snapshot (`_Interval.along_path`), kept inside the shrinking bracket (bisection when a step
    leaves it); to `tolerance` in ρ. Slip rates (D) have no cheap derivative: Brent.
    """

    near: list[_Snapshot] = []  # the last snapshot on the path, with its rates along the path

    def at(rho: float) -> _Snapshot:
        return interval.snapshot(rho, left, guess=near[-1] if near else None)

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
        near[:] = [interval.along_path(snap, left)]
        value, rate = interval.event_value(near[0], index)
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
    solves; its snapshot (stepped from `left`, as every snapshot an event is refined on; Newton
    starts from the last solvable one, which the bisection brings ever closer)."""
    good, lo, hi = left, left.rho, right
    while hi - lo > tolerance:
        middle = 0.5 * (lo + hi)
        try:
            good = interval.snapshot(middle, left, guess=None if good is left else good)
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
