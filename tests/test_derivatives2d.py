"""The 2D engine's analytic derivatives against central differences, at states of real runs:
the slip equations' Jacobian in λ (`_slide_residual_jacobian`), the rates dλ/dρ, dx/dρ and df/dρ of
a configuration, the free nodes' rates and the tips' gap rates, the event functions' rates the
zero-length rules use, the exact roots of stick-only intervals, and the tips' own derivatives."""

import json
from pathlib import Path

import numpy as np
import pytest

from app.frictional import run_frictional, squeeze_velocities
from app.scenario import parse_scenario
from app.solve import build_model, first_contacts
from solver.contact.planar_interval import _make_interval
from solver.grasp import stable_resistance_velocities
from solver.tips import CircularTip, FlatTip
from tests.support import oblique_push

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def oblique_states():
    """(problem, state, velocities, length) at every frame of an oblique push with μ = 0.1."""
    problem, run, velocities = oblique_push(0.006)
    return [(problem, frame, velocities, 0.006) for frame in run.frames[1:]]


@pytest.fixture(scope="module")
def example_states():
    """The same at every frame of the bundled §4.4 example: the squeeze, then Algorithm 1's resistance."""
    scenario = parse_scenario(json.loads((EXAMPLES / "resist_convex.json").read_text()))
    model = build_model(scenario)
    nodes = first_contacts(scenario, model.mesh)
    run = run_frictional(scenario, model.mesh, model.reduction, nodes)
    squeeze_v, length = squeeze_velocities(scenario, model.reduction, nodes["F1"], nodes["F2"])
    a = np.array(scenario.adversary.translation)
    states = []
    for phase, record in run.phases:
        problem = run.problems[phase]
        for frame in record.frames[1:]:
            if phase == "squeeze":
                states.append((problem, frame, squeeze_v, length))
            else:
                velocities = stable_resistance_velocities(problem, frame, a / np.linalg.norm(a), "stable")
                states.append((problem, frame, velocities, float(np.linalg.norm(a))))
    return states


def sliding_states(states):
    chosen = [s for s in states if s[1].sliding.any() and len(s[1].nodes) >= 2]
    assert chosen
    return chosen


def stick_states(states):
    chosen = [s for s in states if not s[1].sliding.any() and len(s[1].nodes) >= 2]
    assert chosen
    return chosen


def residual(interval, rho, coordinates):
    return interval._slide_residual_jacobian(interval.forces(interval.positions(rho, coordinates)), coordinates)[0]


def solved_coordinates(interval, rho, coordinates):
    """The slip equations solved to round-off by Newton (independently of the engine's tolerance)."""
    coordinates = np.array(coordinates, dtype=float)
    if len(coordinates) == 0:
        return coordinates
    for _ in range(40):
        forces = interval.forces(interval.positions(rho, coordinates))
        r, jacobian, _, _ = interval._slide_residual_jacobian(forces, coordinates)
        step = np.linalg.solve(jacobian, -r)
        coordinates += step
        if np.abs(step).max() < 1e-15:
            break
    return coordinates


def around(problem, state, velocities, length):
    """The interval from `state`, its snapshot at the state's ρ and those at ρ ± h (h = 1e-5 of the
    length), each solved to round-off from the one at ρ: (interval, snapshot, {+1: ..., −1: ...}, h)."""
    interval = _make_interval(problem, state, velocities, length)
    rho = state.parameter
    snap = interval.evaluate(rho, solved_coordinates(interval, rho, interval.start_coordinates))
    h = 1e-5 * length
    shots = {sign: interval.evaluate(rho + sign * h, solved_coordinates(interval, rho + sign * h, snap.coordinates)) for sign in (1, -1)}
    return interval, snap, shots, h


def all_states(oblique_states, example_states):
    states = oblique_states + example_states
    assert len(sliding_states(states)) >= 3 and len(stick_states(states)) >= 3
    return states


def test_the_sliding_jacobian_is_the_derivative_of_the_slip_equations(oblique_states, example_states):
    """J = ∂R/∂λ of R_k = f_k·(t̂_k + s_kμ_k n̂_k), on the solution and away from it."""
    checked = 0
    for problem, state, velocities, length in sliding_states(all_states(oblique_states, example_states)):
        interval = _make_interval(problem, state, velocities, length)
        rho, base = state.parameter, interval.start_coordinates
        offsets = np.linspace(-1.0, 1.0, len(base)) * 2e-3
        for coordinates in (base, base + offsets):
            _, jacobian, _, _ = interval._slide_residual_jacobian(interval.forces(interval.positions(rho, coordinates)), coordinates)
            h = 1e-6
            columns = []
            for k in range(len(coordinates)):
                step = np.zeros_like(coordinates)
                step[k] = h
                columns.append((residual(interval, rho, coordinates + step) - residual(interval, rho, coordinates - step)) / (2 * h))
            numeric = np.column_stack(columns)
            np.testing.assert_allclose(jacobian, numeric, rtol=0, atol=1e-6 * np.abs(jacobian).max())
            checked += 1
    assert checked >= 4


def test_configuration_rates_are_the_derivatives_along_the_parameter(oblique_states, example_states):
    """dλ/dρ (from ∂R/∂λ·λ̇ = −∂R/∂ρ), dx/dρ and df/dρ of the contacts against central differences
    of configurations solved at ρ ± h (stick-only states: the affine rates)."""
    for problem, state, velocities, length in all_states(oblique_states, example_states):
        if len(state.nodes) < 2:
            continue
        interval, snap, shots, h = around(problem, state, velocities, length)
        plus, minus = shots[1], shots[-1]
        if len(interval.slide):
            numeric = (plus.coordinates - minus.coordinates) / (2 * h)
            np.testing.assert_allclose(snap.coordinate_rates, numeric, rtol=0, atol=1e-5 * np.abs(snap.coordinate_rates).max())
        for name in ("positions", "forces"):
            analytic = getattr(snap, name[:-1] + "_rates")
            numeric = (getattr(plus, name) - getattr(minus, name)) / (2 * h)
            np.testing.assert_allclose(analytic, numeric, rtol=0, atol=1e-5 * np.abs(analytic).max() + 1e-300)


def test_free_node_rates_and_gap_rates_are_the_derivatives_along_the_parameter(oblique_states, example_states):
    """The free boundary nodes' positions are linear in the contact displacements; their rates and
    every tip's gap rate (used by event A's entry root and the zero-length rule) against differences."""
    for problem, state, velocities, length in all_states(oblique_states, example_states)[::2]:
        if len(state.nodes) < 2:
            continue
        interval, snap, shots, h = around(problem, state, velocities, length)
        rho = state.parameter
        points, rates = interval.free_points(snap)
        numeric = (interval.free_points(shots[1])[0] - interval.free_points(shots[-1])[0]) / (2 * h)
        np.testing.assert_allclose(rates, numeric, rtol=0, atol=1e-5 * np.abs(rates).max())
        for k, finger in enumerate(problem.bodies):
            tip = finger.shape
            gap_rate = tip.gap_rate(points - interval.centers(rho)[k], rates - interval.velocities[k])
            gaps = {sign: tip.gap(interval.free_points(shots[sign])[0] - interval.centers(rho + sign * h)[k]) for sign in (1, -1)}
            numeric = (gaps[1] - gaps[-1]) / (2 * h)
            np.testing.assert_allclose(gap_rate, numeric, rtol=0, atol=1e-5 * np.abs(gap_rate).max())


def test_event_function_rates_used_by_the_zero_length_rules(oblique_states, example_states):
    """B: d(f·n̂)/dρ (with dn̂/dλ·λ̇ for sliders); C: d(μf_n − |f_t|)/dρ = μ ḟ_n − sign(f_t) ḟ_t for sticking nodes."""
    for problem, state, velocities, length in all_states(oblique_states, example_states):
        if len(state.nodes) < 2:
            continue
        interval, snap, shots, h = around(problem, state, velocities, length)
        values = {}
        for sign in (1, -1):
            values[sign], labels = interval.event_values(shots[sign])
        numeric = dict(zip(labels, (values[1] - values[-1]) / (2 * h)))
        normals, tangents = interval.normals_tangents(snap.coordinates)
        slide_index = {int(t): k for k, t in enumerate(interval.slide)}
        for t, node in enumerate(state.nodes.tolist()):
            finger = int(state.body[t])
            f_n_rate = snap.force_rates[t] @ normals[t]
            if t in slide_index:
                tip = interval.tips[t]
                lam = snap.coordinates[slide_index[t]]
                f_n_rate += snap.forces[t] @ tip.normal_derivative(lam) * snap.coordinate_rates[slide_index[t]]
            scale = interval.force_scale
            assert f_n_rate / scale == pytest.approx(numeric[("B", node, finger)], abs=1e-5 * abs(f_n_rate / scale) + 1e-9)
            if not state.sliding[t]:
                f_t, f_t_rate = snap.forces[t] @ tangents[t], snap.force_rates[t] @ tangents[t]
                if abs(f_t) > 1e-6 * scale:  # |f_t| is not differentiable at 0
                    analytic = (interval.mu[t] * f_n_rate - np.sign(f_t) * f_t_rate) / scale
                    assert analytic == pytest.approx(numeric[("C", node, finger)], abs=1e-5 * abs(analytic) + 1e-9)


def test_stick_only_roots_are_exact_zeros_of_the_event_functions(oblique_states, example_states):
    """With every contact sticking, B and C are linear roots and A a tip's closed-form entry root:
    at each root its event function vanishes, and it is positive just before."""
    checked = {"A": 0, "B": 0, "C": 0}
    for problem, state, velocities, length in stick_states(all_states(oblique_states, example_states)):
        interval = _make_interval(problem, state, velocities, length)
        snap = interval.snapshot(state.parameter, interval.start_coordinates)
        for rho, kind, node, finger in sorted(interval.affine_roots(snap, 2 * length))[:12]:
            values, labels = interval.event_values(interval.snapshot(rho, snap.coordinates))
            before, _ = interval.event_values(interval.snapshot(rho - 1e-6 * length, snap.coordinates))
            index = labels.index((kind, node, finger))  # C: one function, μf_n − |f_t|, for both sides of the cone
            assert abs(values[index]) < 1e-9 and before[index] > 0
            checked[kind] += 1
    assert checked["A"] >= 3 and checked["C"] >= 1


@pytest.mark.parametrize("tip", [CircularTip(0.02), FlatTip((0.3, -1.0))])
def test_tip_surface_derivatives_and_gap_rates(tip):
    rng = np.random.default_rng(0)
    lam = rng.uniform(-3.0, 3.0, 7) if isinstance(tip, CircularTip) else rng.uniform(-0.05, 0.05, 7)
    h = 1e-6
    for function, derivative in (
        (tip.point, tip.point_derivative),
        (tip.normal, tip.normal_derivative),
        (tip.tangent, tip.tangent_derivative),
    ):
        numeric = (function(lam + h) - function(lam - h)) / (2 * h)
        np.testing.assert_allclose(derivative(lam), numeric, rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.einsum("ij,ij->i", tip.normal(lam), tip.tangent(lam)), 0.0, atol=1e-15)
    points = rng.uniform(-0.05, 0.05, (7, 2))
    rates = rng.normal(size=(7, 2))
    numeric = (tip.gap(points + h * rates) - tip.gap(points - h * rates)) / (2 * h)
    np.testing.assert_allclose(tip.gap_rate(points, rates), numeric, rtol=0, atol=1e-8)
    start = tip.point(lam) + 0.01 * tip.normal(lam)  # outside, 10 mm off the surface
    approach = -tip.normal(lam) + 0.3 * tip.tangent(lam)
    entry = tip.entry_parameter(start, approach)
    assert np.all(np.isfinite(entry)) and np.all(entry > 0)
    np.testing.assert_allclose(tip.gap(start + entry[:, None] * approach), 0.0, atol=1e-15)
