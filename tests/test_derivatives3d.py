"""Finite-difference checks of the analytic derivatives the 3D engine uses (issue 13).

On configurations of the §5.5 pickup with frictional sliders on both fingertips and the table:
the Jacobian of the slip equations (`solver.contact.slip.slip_system`, the Newton matrix) and their
parameter derivative, the rates of a snapshot (the linearised rate problem) against a short
implicit step, the event functions' rates (B, C on contacts, A on free nodes) along the path,
and the shapes' gap rates and slide derivatives.
"""

from dataclasses import replace

import numpy as np
import pytest

from solver.contact.slip import _solve_slip_system, slip_system
from solver.contact.solid_interval import _Interval
from solver.mesh3d import sphere_mesh
from solver.pickup import SECTION_5_5, grasp_problem, pick_up, resting_solid
from solver.tips3d import HemisphericalTip, Platen

UP = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
PARAMETERS = replace(SECTION_5_5, lift_criterion="count")


@pytest.fixture(scope="module")
def sliding_intervals():
    """Intervals of the lift phase whose frames have at least three frictional sliders, with their start snapshots."""
    solid = resting_solid(sphere_mesh(0.05), 5e4, 0.03, 0.42)
    result = pick_up(solid, PARAMETERS)
    problem = grasp_problem(solid, PARAMETERS)
    lift = result.phases["lift"]
    found = []
    for frame in lift.frames:
        if np.sum(frame.slip_dofs == 1) >= 3:
            interval = _Interval(problem, frame, UP, 0.0)
            interval.force_scale = float(np.abs(frame.forces).max())
            interval.length = PARAMETERS.lift_height
            found.append((interval, interval.snapshot(frame.parameter)))
    assert len(found) >= 3
    return found


def test_the_slip_jacobian_is_the_derivative_of_the_slip_equations(sliding_intervals):
    rng = np.random.default_rng(1)
    for interval, snap in sliding_intervals[:4]:
        base = snap.positions - interval.centers(snap.rho)[interval.state.body]
        x = interval._unknowns(snap.coordinates, np.zeros(interval.m), snap.directions)
        x = x + 1e-5 * rng.standard_normal(len(x))  # away from the solution and from a zero step
        rho = snap.rho + 1e-4

        def residual(vector, at=rho):
            return slip_system(interval, at, *interval._split(vector), base)[1]

        _, _, blocks, rate = slip_system(interval, rho, *interval._split(x), base)
        jacobian = blocks.dense()
        h = 1e-7
        numeric = np.column_stack([(residual(x + h * e) - residual(x - h * e)) / (2 * h) for e in np.eye(len(x))])
        assert np.abs(numeric - jacobian).max() <= 1e-6 * max(1.0, np.abs(jacobian).max())
        numeric_rate = (residual(x, rho + 1e-8) - residual(x, rho - 1e-8)) / 2e-8
        assert np.abs(numeric_rate - rate).max() <= 1e-6 * max(1.0, np.abs(rate).max())


def test_the_condensed_newton_solve_is_the_full_solve(sliding_intervals):
    """`_solve_slip_system` (each frictional slider's own four equations condensed on their null
    space) solves the same system as a dense LU, and each slider's own rows involve only its own
    unknowns (the structure the condensation relies on)."""
    for interval, snap in sliding_intervals[:4]:
        base = snap.positions - interval.centers(snap.rho)[interval.state.body]
        x = interval._unknowns(snap.coordinates, np.full(interval.m, 1e-4), snap.directions)
        _, residual, blocks, _ = slip_system(interval, snap.rho + 1e-4, *interval._split(x), base)
        jacobian, layout = blocks.dense(), interval.layout
        for rows, cols in zip(layout.local_rows, layout.local_cols):
            outside = np.delete(jacobian[rows], cols, axis=1)
            assert not np.any(outside)
        dense = np.linalg.solve(jacobian, -residual)
        condensed = _solve_slip_system(layout, blocks, -residual)
        assert np.abs(condensed - dense).max() <= 1e-8 * np.abs(dense).max()
        assert np.abs(jacobian @ condensed + residual).max() <= 1e-10 * np.abs(residual).max()


def test_snapshot_rates_are_the_derivatives_of_a_short_implicit_step(sliding_intervals):
    """Slip coordinates, slips, positions and forces after a step h from the snapshot are its own plus h·rates, to O(h²).

    (A snapshot with a slider at the cone's apex takes its rates from a step of its own, not from
    the linearisation: those are left out.)"""
    regular = [(interval, snap) for interval, snap in sliding_intervals if not np.any(interval._apex_rows(snap))]
    assert len(regular) >= 2
    for interval, snap in regular[:4]:
        errors = []
        for h in (1e-7, 1e-8):
            coordinates, slips, _, values = interval.solve_sliding(snap.rho + h, snap)
            errors.append(
                max(
                    np.abs((values[4] - snap.forces) / h - snap.force_rates).max() / np.abs(snap.force_rates).max(),
                    np.abs((coordinates - snap.coordinates) / h - snap.coordinate_rates).max() / np.abs(snap.coordinate_rates).max(),
                    np.abs(slips / h - snap.slip_rates).max() / np.abs(snap.slip_rates).max(),
                )
            )
        assert errors[1] <= 1e-3
        assert errors[1] <= 0.3 * errors[0] or errors[1] <= 1e-7  # the difference converges to the rate at first order


def test_path_rates_are_the_derivative_of_the_step_from_its_base(sliding_intervals):
    """`along_path`: the ρ-derivative of snapshot(ρ, base) for a finite step from its base (what
    Newton on an event function follows), against central differences of the step's solution."""
    for interval, snap in sliding_intervals[:4]:
        rho, h = snap.rho + 0.01 * interval.length, 1e-6 * interval.length
        stepped = interval.snapshot(rho, snap)
        path = interval.along_path(stepped, snap)
        numeric = (interval.snapshot(rho + h, snap).positions - interval.snapshot(rho - h, snap).positions) / (2 * h)
        scale = np.abs(path.position_rates).max()
        assert np.abs(path.position_rates - numeric).max() <= 1e-5 * scale
        numeric_forces = (interval.snapshot(rho + h, snap).forces - interval.snapshot(rho - h, snap).forces) / (2 * h)
        assert np.abs(path.force_rates - numeric_forces).max() <= 1e-5 * np.abs(path.force_rates).max()


def test_event_function_rates_along_the_path(sliding_intervals):
    """B and C (contact) and A (free node) event rates against a forward difference along the implicit path."""
    checked = 0
    for interval, snap in sliding_intervals[:3]:
        values = interval.event_values(snap)
        h = 1e-7
        ahead = interval.event_values(interval.snapshot(snap.rho + h, snap))
        for index in range(len(values)):
            kind, _, _ = interval.label(index)
            if kind == "D":
                continue
            value, rate = interval.event_value(snap, index)
            assert value == pytest.approx(values[index], abs=1e-12)
            numeric = (ahead[index] - values[index]) / h
            assert numeric == pytest.approx(rate, rel=1e-3, abs=1e-3 * max(1.0, abs(rate)))
            checked += 1
    assert checked > 100


@pytest.mark.parametrize("shape", [HemisphericalTip(0.02), Platen((0.3, -0.2, 1.0))], ids=["tip", "platen"])
def test_gap_rates_and_slide_derivatives_of_the_shapes(shape):
    rng = np.random.default_rng(2)
    points = rng.normal(size=(5, 3)) * 0.03
    rates = rng.normal(size=(5, 3))
    h = 1e-7
    numeric = (shape.gap(points + h * rates) - shape.gap(points - h * rates)) / (2 * h)
    assert np.allclose(numeric, shape.gap_rate(points, rates), rtol=1e-6, atol=1e-9)
    start = np.array([shape.project(p) for p in points])
    basis = shape.tangent_basis(start)
    coordinates = rng.normal(size=(5, 2)) * 1e-3
    position, derivative, normal_derivative = shape.slide(start, basis, coordinates)
    for c in range(2):
        step = np.zeros((5, 2))
        step[:, c] = h
        ahead, behind = shape.slide(start, basis, coordinates + step)[0], shape.slide(start, basis, coordinates - step)[0]
        assert np.allclose((ahead - behind) / (2 * h), derivative[:, c], atol=1e-7)
        normals = (shape.normal(ahead) - shape.normal(behind)) / (2 * h)
        assert np.allclose(normals, normal_derivative[:, c], atol=1e-5)
    assert np.allclose(shape.gap(position), 0.0, atol=1e-15)  # slides stay on the surface
