"""The 3D engine checks every frame before recording it (`solver.contact.solid.check_frame`), and the
lift decision holds under refinement (issue 13).

The checker is shown to pass the engine's frames and to refuse hand-broken copies of them, one
invariant at a time, so that it cannot pass vacuously.
"""

from dataclasses import replace

import numpy as np
import pytest

from solver.contact.engine import ContactInvariantError
from solver.contact.solid_frames import check_frame
from solver.contact.solid_interval import _Interval
from solver.mesh3d import sphere_mesh
from solver.pickup import SECTION_5_5, grasp_problem, pick_up, resting_solid

UP = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def lifted():
    solid = resting_solid(sphere_mesh(0.05), 5e4, 0.03, 0.42)
    parameters = replace(SECTION_5_5, lift_criterion="count")
    return solid, parameters, pick_up(solid, parameters)


@pytest.fixture(scope="module")
def frame(lifted):
    """A lift frame with frictional sliders on a fingertip, sticking tip contacts and table contacts."""
    solid, parameters, result = lifted
    problem = grasp_problem(solid, parameters)
    for state in result.phases["lift"].frames:
        tips = state.body != 2
        if np.sum(state.slip_dofs[tips] == 1) >= 2 and np.sum(state.slip_dofs[tips] == 0) >= 2 and np.any(~tips):
            interval = _Interval(problem, state, UP, 0.0)
            interval.force_scale, interval.length = float(np.abs(state.forces).max()), parameters.lift_height
            return problem, state, interval, interval.snapshot(state.parameter)
    raise AssertionError("no lift frame with sliders and sticking tip contacts")


def broken(frame, **changes):
    problem, state, interval, snap = frame
    return problem, state, interval, replace(snap, **changes)


def test_the_engines_frames_pass(frame):
    check_frame(*frame)


def test_a_tensile_contact_is_refused(frame):
    _, state, _, snap = frame
    forces = snap.forces.copy()
    forces[0] = -snap.normals[0] * 0.5
    with pytest.raises(ContactInvariantError) as error:
        check_frame(*broken(frame, forces=forces))
    assert error.value.invariant == "tension" and int(state.nodes[0]) in sum(error.value.violations.values(), ())


def test_a_sticking_force_outside_its_cone_is_refused(frame):
    _, state, interval, snap = frame
    t = int(np.flatnonzero(state.slip_dofs == 0)[0])
    normal = snap.normals[t]
    side = np.cross(normal, [1.0, 0.0, 0.0])
    forces = snap.forces.copy()
    forces[t] = normal + 2 * interval.mu[t] * side / np.linalg.norm(side)
    with pytest.raises(ContactInvariantError, match="'cone'"):
        check_frame(*broken(frame, forces=forces))


def test_a_slider_off_its_cone_or_with_its_slip_is_refused(frame):
    _, state, _, snap = frame
    t = int(np.flatnonzero(state.slip_dofs == 1)[0])
    directions = snap.directions.copy()
    directions[t] = -directions[t]  # friction along the slip instead of against it
    with pytest.raises(ContactInvariantError, match="'off_cone'"):
        check_frame(*broken(frame, directions=directions))
    rates = snap.slip_rates.copy()
    rates[t] = -abs(rates[t]) - 1.0  # slipping backwards
    with pytest.raises(ContactInvariantError, match="'slip_direction'"):
        check_frame(*broken(frame, slip_rates=rates))


def test_a_free_node_inside_a_body_is_refused(frame):
    problem, state, interval, snap = frame
    centers = state.centers.copy()
    centers[2, 2] += 0.005  # the table 5 mm higher: nodes near it are inside
    moved = _Interval(problem, replace(state, centers=centers), UP, 0.0, interval.config)
    moved.force_scale, moved.length = interval.force_scale, interval.length
    with pytest.raises(ContactInvariantError) as error:
        check_frame(problem, state, moved, snap)
    assert error.value.invariant == "penetration" and "table" in error.value.violations


def test_unbalanced_forces_are_refused(frame):
    _, _, _, snap = frame
    with pytest.raises(ContactInvariantError) as error:
        check_frame(*broken(frame, forces=1.01 * snap.forces))
    assert error.value.invariant == "equilibrium"


def test_two_refinements_lift_at_depths_within_five_percent():
    """The trial lift test's decision on the §5.5 set-up, the tips placed at the same surface points on
    every mesh: the thesis' mesh and a finer uniform one both lift, at squeeze depths within 5 %
    (the convergence study, docs/validation/lift-convergence.md: 14.82, 14.46, 14.20, 14.22 mm at
    328, 500, 700, 1,000 surface vertices)."""
    depths = []
    for resolution, coarsening in ((328, 2.0), (500, 1.0)):
        solid = resting_solid(sphere_mesh(0.05, resolution, interior_coarsening=coarsening), 5e4, 0.03, 0.42)
        result = pick_up(solid, replace(SECTION_5_5, placement="surface"))
        assert result.status == "lifted", result.reason
        depths.append(result.lift_depth)
    assert abs(depths[1] - depths[0]) <= 0.05 * depths[1]


def test_the_slip_path_converges_with_the_step():
    """The sliders' implicit steps are first order in `step_fraction`: halving it twice changes the
    release height by 2 µm and then 1 µm (of 11.59 mm) and leaves every decision as it was."""
    solid = resting_solid(sphere_mesh(0.05), 5e4, 0.03, 0.42)
    runs = [pick_up(solid, replace(SECTION_5_5, lift_criterion="count", step_fraction=step)) for step in (0.02, 0.01, 0.005)]
    kinds = [[(e.type, e.body, e.node) for phase in run.phases.values() for e in phase.events] for run in runs]
    assert kinds[0] == kinds[1] == kinds[2]
    assert runs[0].lift_depth == runs[1].lift_depth == runs[2].lift_depth
    heights = [run.release_height for run in runs]
    assert abs(heights[1] - heights[0]) < 5e-4 * heights[0]
    assert abs(heights[2] - heights[1]) < abs(heights[1] - heights[0])
