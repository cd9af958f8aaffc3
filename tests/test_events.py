"""The event engine against mechanics: equilibrium, Coulomb's law, exact event location, a brute-force run."""

import numpy as np
import pytest

from solver.contact.engine import Body, NonConvergenceError
from solver.contact.planar import advance, initial_state
from solver.contact.planar_state import ContactProblem
from solver.fem import plane_stress_stiffness
from solver.grasp import touching_center
from solver.incremental import incremental_advance
from solver.mesh import ellipse_mesh
from solver.reduced import ContactReduction
from solver.tips import CircularTip
from tests.support import FOAM, boundary_node_near, check_mechanics

RADIUS = 0.02


@pytest.fixture(scope="module")
def disc():
    mesh = ellipse_mesh((0.05, 0.04), 0.004)
    K = plane_stress_stiffness(mesh.nodes, mesh.triangles, **FOAM)
    return mesh, ContactReduction(K, mesh.nodes)


def squeeze_setup(disc, mu):
    mesh, red = disc
    i, j = boundary_node_near(mesh, (-0.05, 0.0)), boundary_node_near(mesh, (0.05, 0.0))
    fingers = (Body("F1", CircularTip(RADIUS), mu), Body("F2", CircularTip(RADIUS), mu))
    problem = ContactProblem(red, mesh.boundary, fingers)
    centers = np.array([touching_center(mesh.nodes, mesh.boundary, n, RADIUS) for n in (i, j)])
    return problem, initial_state(problem, centers, [[i], [j]])


# F1 pushes obliquely while F2 holds still: contact segments grow, nodes slide and re-stick.
OBLIQUE = np.array([[1.0, 0.15], [0.0, 0.0]])
DEPTH = 0.006


@pytest.fixture(scope="module")
def oblique_run(disc):
    problem, state = squeeze_setup(disc, mu=0.1)
    return problem, state, advance(problem, state, DEPTH, OBLIQUE)


def test_every_frame_is_in_equilibrium_obeys_coulomb_and_has_no_penetration(oblique_run):
    problem, _, run = oblique_run
    kinds = {event.type for event in run.events}
    assert {"A", "C"} <= kinds  # contacts grow and nodes start to slide
    assert sum(len(indices) for indices in run.frame_events) == len(run.events)  # each event in one frame
    for frame in run.frames[1:]:
        check_mechanics(problem, frame)


def test_sliding_nodes_move_in_the_sense_their_friction_opposes(oblique_run):
    problem, _, run = oblique_run
    for before, after in zip(run.frames[:-1], run.frames[1:]):
        for t, node in enumerate(before.nodes):
            if not before.sliding[t] or node not in after.nodes:
                continue
            u = list(after.nodes).index(node)
            tip = problem.bodies[before.body[t]].shape
            moved = tip.coordinate(after.relative[u]) - tip.coordinate(before.relative[t])
            assert before.slip_sign[t] * moved >= -1e-12


def test_result_does_not_change_when_the_step_is_ten_times_smaller(disc, oblique_run):
    problem, state, coarse = oblique_run
    fine = advance(problem, state, DEPTH, OBLIQUE, step_fraction=0.002)
    assert [(e.type, e.body, e.node) for e in fine.events] == [(e.type, e.body, e.node) for e in coarse.events]
    for a, b in zip(fine.events, coarse.events):
        assert abs(a.parameter - b.parameter) <= 1e-10 * DEPTH
    np.testing.assert_array_equal(fine.state.nodes, coarse.state.nodes)
    np.testing.assert_array_equal(fine.state.sliding, coarse.state.sliding)
    np.testing.assert_allclose(fine.state.forces, coarse.state.forces, rtol=0, atol=1e-9 * np.abs(coarse.state.forces).max())
    np.testing.assert_allclose(fine.work, coarse.work, rtol=1e-6)


def test_events_are_located_to_1e10_of_the_range(oblique_run):
    """Stopping just before an event's parameter shows none of it; just after, it has happened."""
    problem, state, run = oblique_run
    for event in [e for e in run.events if e.parameter > 0][:4]:
        before = advance(problem, state, event.parameter - 1e-10 * DEPTH, OBLIQUE)
        after = advance(problem, state, event.parameter + 1e-10 * DEPTH, OBLIQUE)
        key = (event.type, event.body, event.node)
        assert key not in [(e.type, e.body, e.node) for e in before.events if e.parameter == event.parameter]
        assert key in [(e.type, e.body, e.node) for e in after.events]


def test_event_driven_run_matches_a_brute_force_run_with_small_increments(oblique_run):
    problem, state, run = oblique_run
    brute = incremental_advance(problem, state, DEPTH, OBLIQUE, increments=1500)
    order = np.argsort(run.state.nodes)
    brute_order = np.argsort(brute.nodes)
    np.testing.assert_array_equal(run.state.nodes[order], brute.nodes[brute_order])
    np.testing.assert_array_equal(run.state.sliding[order], brute.sliding[brute_order])
    scale = np.abs(run.state.forces).max()
    assert np.abs(run.state.forces[order] - brute.forces[brute_order]).max() < 0.01 * scale


def test_work_equals_the_integral_of_force_over_displacement(oblique_run, disc):
    """Eq. 4.12 accumulated over the run equals ∫ f·dδ computed from a dense sampling of states."""
    problem, state, run = oblique_run
    states = [state]
    for _ in range(300):
        states.append(advance(problem, states[-1], DEPTH / 300, OBLIQUE, step_fraction=0.5).state)
    work = np.zeros(2)
    for a, b in zip(states[:-1], states[1:]):
        for k in range(2):
            common = np.intersect1d(a.nodes[a.body == k], b.nodes[b.body == k])
            for node in common:
                fa, fb = a.forces[list(a.nodes).index(node)], b.forces[list(b.nodes).index(node)]
                work[k] += 0.5 * (fa + fb) @ (b.displacements[node] - a.displacements[node])
    np.testing.assert_allclose(run.work, work, rtol=2e-3)


def test_a_held_grasp_does_not_creep(disc):
    problem, state = squeeze_setup(disc, mu=0.4)
    held = advance(problem, state, 0.004, np.array([[1.0, 0.0], [-1.0, 0.0]])).state
    assert not held.sliding.any()
    current = held
    for _ in range(1000):
        current = advance(problem, current, 1e-3, np.zeros((2, 2))).state
    np.testing.assert_array_equal(current.nodes, held.nodes)
    np.testing.assert_allclose(current.displacements, held.displacements, rtol=0, atol=1e-18)
    np.testing.assert_allclose(current.forces, held.forces, rtol=0, atol=1e-12)


def test_runaway_event_sequences_raise_a_typed_error_naming_node_and_event(disc):
    problem, state = squeeze_setup(disc, mu=0.1)
    with pytest.raises(NonConvergenceError) as error:
        advance(problem, state, DEPTH, OBLIQUE, max_events=2)
    assert error.value.node is not None and error.value.event in ("A", "B", "C", "D")
    assert str(error.value.node) in str(error.value)


@pytest.mark.parametrize("bad", [dict(length=-1.0), dict(length=float("nan")), dict(step_fraction=0.0)])
def test_bad_engine_arguments_are_rejected(disc, bad):
    problem, state = squeeze_setup(disc, mu=0.1)
    arguments = dict(length=DEPTH, step_fraction=0.02) | bad
    with pytest.raises(ValueError, match=next(iter(bad))):
        advance(problem, state, arguments["length"], OBLIQUE, step_fraction=arguments["step_fraction"])


def test_simultaneous_events_are_processed_together_in_a_fixed_order():
    """All nodes of a frictionless platen slide at once: one frame, events ordered by (type, finger, node)."""
    from solver.analytic import platen_block

    block = platen_block(0.0)
    velocities = np.array([[0.0, -1.0], [0.0, 0.0], [0.0, 0.0]])
    first = advance(block.problem, block.state, 1e-4, velocities)
    again = advance(block.problem, block.state, 1e-4, velocities)
    assert [(e.type, e.body, e.node, e.parameter) for e in first.events] == [(e.type, e.body, e.node, e.parameter) for e in again.events]
    opening = [first.events[i] for i in first.frame_events[1]]
    assert len(opening) == len(block.state.nodes) - 1  # every platen node but the pin, in one frame
    assert {e.parameter for e in opening} == {0.0} and {e.type for e in opening} == {"C"}
    order = [(["top", "bottom", "pin"].index(e.body), e.node) for e in opening]
    assert order == sorted(order)
