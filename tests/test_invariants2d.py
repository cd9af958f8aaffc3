"""The 2D engine enforces its invariants: admissible initial contacts, and every recorded frame
compressive, inside/on its friction cones, sliding the way its friction opposes, free of
penetration and in equilibrium — or a typed error naming the finger and the nodes."""

import copy
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.frictional import run_frictional, squeeze_velocities
from app.plan import candidate_scenario, plan_scenario, pristine_model
from app.scenario import ScenarioError, load_scenario, parse_scenario
from app.solve import build_model, first_contacts, solve_scenario
from solver.analytic import platen_block
from solver.contact.engine import Body, ContactInvariantError, NonConvergenceError
from solver.contact.planar import advance, initial_state
from solver.contact.planar_frames import check_invariants
from solver.contact.planar_state import ContactProblem
from solver.grasp import stable_resistance_velocities, touching_center
from solver.tips import CircularTip
from tests.support import check_mechanics, oblique_push

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

# A 0.1 m square with a 90° V-notch in its top edge, apex at (0, 0.02); F1 at the apex, F2 below.
NOTCH = [[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [0.03, 0.05], [0.0, 0.02], [-0.03, 0.05], [-0.05, 0.05]]
APEX = np.array([0.0, 0.02])


def notch_scenario(tip_radius: float, depth: float = 0.003) -> dict:
    return {
        "schema": 1,
        "name": "v_notch",
        "analysis": "frictional",
        "object": {"shape": "polygon", "vertices": NOTCH, "edge_length": 0.004},
        "material": {"E": 2.0e5, "nu": 0.3, "thickness": 0.01},
        "fingers": {"F1": {"point": APEX.tolist(), "tip_radius": tip_radius}, "F2": {"point": [0.0, -0.05]}},
        "squeeze": {"kind": "stable", "depth": depth},
    }


def notch_run(tip_radius: float):
    scenario = parse_scenario(notch_scenario(tip_radius))
    model = build_model(scenario)
    nodes = first_contacts(scenario, model.mesh)
    return scenario, model, nodes


def test_a_tip_overlapping_a_v_notch_is_refused_naming_the_finger_and_the_nodes():
    """At the apex of a 90° notch a 20 mm tip touching along the bisector reaches r·sin 45° from
    both flanks: the flank nodes within r of its centre are inside it. The engine refuses the state
    (typed error) and the scenario layer names fingers.F1 and the nodes."""
    scenario, model, nodes = notch_run(0.02)
    mesh = model.mesh
    apex = nodes["F1"]
    np.testing.assert_allclose(mesh.nodes[apex], APEX, atol=1e-12)
    center = APEX + np.array([0.0, 0.02])  # the bisector is the outward normal at the apex
    distance = np.linalg.norm(mesh.nodes[mesh.boundary] - center, axis=1)
    expected = sorted(int(q) for q in mesh.boundary[distance < 0.02 - 1e-9] if q != apex)
    assert len(expected) == 14  # seven flank nodes each side
    problem = ContactProblem(model.reduction, mesh.boundary, (Body("F1", CircularTip(0.02), 0.4), Body("F2", CircularTip(0.02), 0.4)))
    centers = np.array([touching_center(mesh.nodes, mesh.boundary, nodes[name], 0.02) for name in ("F1", "F2")])
    with pytest.raises(ContactInvariantError) as error:
        initial_state(problem, centers, [[apex], [nodes["F2"]]])
    assert error.value.invariant == "penetration" and error.value.body == "F1"
    assert sorted(error.value.nodes) == expected
    with pytest.raises(ScenarioError) as refused:
        solve_scenario(scenario)
    message = str(refused.value)
    assert message.startswith("fingers.F1: ") and "overlaps the object" in message
    assert all(str(node) in message for node in expected)


def largest_fitting_radius(message: str) -> float:
    return float(message.split("fits up to radius ")[1].split(" m")[0])


def test_the_largest_tip_that_fits_the_notch_is_stated_and_is_exact():
    with pytest.raises(ScenarioError) as refused:
        solve_scenario(parse_scenario(notch_scenario(0.02)))
    fits = largest_fitting_radius(str(refused.value))
    # the flank nodes next to the apex are one boundary spacing s along 45° flanks: r ≤ s/√2
    _, model, nodes = notch_run(0.02)
    loop = model.mesh.boundary.tolist()
    k = loop.index(nodes["F1"])
    spacing = np.linalg.norm(model.mesh.nodes[loop[k + 1]] - APEX)
    assert fits == pytest.approx(spacing / np.sqrt(2), rel=1e-3)
    with pytest.raises(ScenarioError, match="^fingers.F1: "):
        solve_scenario(parse_scenario(notch_scenario(1.01 * fits)))
    assert solve_scenario(parse_scenario(notch_scenario(0.99 * fits)))["status"] == "completed"


def test_a_tip_that_fits_the_notch_gives_a_run_whose_every_frame_holds_the_invariants():
    scenario, model, nodes = notch_run(0.0025)
    run = run_frictional(scenario, model.mesh, model.reduction, nodes)
    assert run.status == "completed"
    ((phase, squeeze),) = run.phases
    problem = run.problems[phase]
    kinds = {event.type for event in squeeze.events}
    assert {"A", "C"} <= kinds  # the contact grows into the notch and slides on its flanks
    velocities = squeeze_direction(scenario, model.reduction, nodes)
    for frame in squeeze.frames:
        check_invariants(problem, frame, velocities)
        if len(frame.nodes) and np.abs(frame.forces).max() > 0:
            check_mechanics(problem, frame, tolerance=1e-8)


def squeeze_direction(scenario, reduction, nodes):
    """The squeeze's finger velocities per unit parameter (2, 2)."""
    return squeeze_velocities(scenario, reduction, nodes["F1"], nodes["F2"])[0]


def test_touching_nodes_join_at_the_start_by_the_event_rules():
    """A flat platen on a flat edge given one contact node: the other edge nodes touch (gap 0) and
    the press drives them in, so they join at ρ = 0 (events A), all compressive, before any travel."""
    block = platen_block(0.3)
    rest = block.problem.rest
    problem = ContactProblem(block.problem.reduction, block.problem.boundary, block.problem.bodies[:2])
    edges = [block.state.nodes[block.state.body == k] for k in (0, 1)]
    middle = [int(edge[np.argmin(np.abs(rest[edge, 0]))]) for edge in edges]
    state = initial_state(problem, block.state.centers[:2], [[middle[0]], [middle[1]]])
    run = advance(problem, state, 1e-4, np.array([[0.0, -1.0], [0.0, 0.0]]))
    opening = [run.events[i] for i in run.frame_events[1]]
    assert run.frames[1].parameter == 0.0 and "A" in {e.type for e in opening}  # (corner nodes slip at once: C)
    assert len(run.frames[1].nodes) == len(edges[0]) + len(edges[1]) + 1  # both edges and the pin's place
    for frame in run.frames[1:]:
        check_mechanics(problem, frame)


# --------------------------------------------------------------------------- the checker itself


@pytest.fixture(scope="module")
def oblique():
    """F1 pushes obliquely into an elliptical sheet (μ = 0.1), F2 holds: sticking and sliding contacts."""
    problem, run, velocities = oblique_push(0.006)
    frame = run.frames[-1]
    assert frame.sliding.any() and (~frame.sliding).any()
    return problem, frame, velocities


def normal_tangent(problem, frame, t):
    tip = problem.bodies[frame.body[t]].shape
    coordinate = tip.coordinate(frame.relative[t])
    return tip.normal(coordinate), tip.tangent(coordinate)


def with_force(frame, t, force):
    forces = frame.forces.copy()
    forces[t] = force
    return replace(frame, forces=forces)


def test_the_checker_passes_a_valid_frame(oblique):
    problem, frame, velocities = oblique
    check_invariants(problem, frame)
    check_invariants(problem, frame, velocities)


def test_the_checker_refuses_a_tensile_contact(oblique):
    problem, frame, _ = oblique
    t = int(np.flatnonzero(~frame.sliding)[0])
    n, _ = normal_tangent(problem, frame, t)
    f = frame.forces[t]
    with pytest.raises(ContactInvariantError) as error:
        check_invariants(problem, with_force(frame, t, f - 2 * (f @ n) * n))  # normal component reversed
    assert error.value.invariant == "tension"
    assert error.value.violations == {problem.bodies[frame.body[t]].name: (int(frame.nodes[t]),)}
    assert str(frame.nodes[t]) in str(error.value)


def test_the_checker_refuses_a_sticking_force_outside_its_cone(oblique):
    problem, frame, _ = oblique
    t = int(np.flatnonzero(~frame.sliding)[0])
    n, tangent = normal_tangent(problem, frame, t)
    f_n = frame.forces[t] @ n
    with pytest.raises(ContactInvariantError) as error:
        check_invariants(problem, with_force(frame, t, f_n * n + 1.5 * 0.1 * f_n * tangent))
    assert error.value.invariant == "cone" and error.value.nodes == (int(frame.nodes[t]),)


def test_the_checker_refuses_a_sliding_force_off_its_cone_or_with_the_slip(oblique):
    problem, frame, _ = oblique
    t = int(np.flatnonzero(frame.sliding)[0])
    n, tangent = normal_tangent(problem, frame, t)
    f_n = frame.forces[t] @ n
    assert f_n > 0.1 * np.abs(frame.forces).max()
    for f_t in (-0.5 * frame.slip_sign[t] * 0.1 * f_n, +frame.slip_sign[t] * 0.1 * f_n):  # inside; on the cone but along the slip
        with pytest.raises(ContactInvariantError) as error:
            check_invariants(problem, with_force(frame, t, f_n * n + f_t * tangent))
        assert error.value.invariant == "off_cone" and error.value.nodes == (int(frame.nodes[t]),)


def test_the_checker_refuses_a_slip_against_its_friction(oblique):
    """The slip rates are linear in the finger velocities: reversed, every slider would slide against
    the sense its friction opposes (the engine makes such nodes stick, event D, before recording)."""
    problem, frame, velocities = oblique
    with pytest.raises(ContactInvariantError) as error:
        check_invariants(problem, frame, -velocities)
    assert error.value.invariant == "slip_direction"
    sliders = {int(node) for node in frame.nodes[frame.sliding]}
    assert set(sum(error.value.violations.values(), ())) == sliders


def test_the_checker_refuses_a_penetrating_tip(oblique):
    problem, frame, _ = oblique
    free = np.setdiff1d(problem.boundary, frame.nodes[frame.body == 1])
    tip = problem.bodies[1].shape
    closest = tip.gap(problem.rest[free] + frame.displacements[free] - frame.centers[1]).min()
    centers = frame.centers.copy()
    centers[1] += np.array([-(closest + 5e-4), 0.0])  # F2 (at +x, pressing along −x) moved into the sheet
    with pytest.raises(ContactInvariantError) as error:
        check_invariants(problem, replace(frame, centers=centers))
    assert error.value.invariant == "penetration" and error.value.body == "F2" and len(error.value.nodes) >= 1


def test_the_checker_refuses_unbalanced_forces(oblique):
    problem, frame, _ = oblique
    forces = frame.forces.copy()
    forces[frame.body == 0] *= 1.001  # cones are homogeneous: only the balance breaks
    with pytest.raises(ContactInvariantError) as error:
        check_invariants(problem, replace(frame, forces=forces))
    assert error.value.invariant == "equilibrium"


def test_the_engine_refuses_to_start_from_an_invalid_state(oblique):
    problem, frame, velocities = oblique
    t = int(np.flatnonzero(~frame.sliding)[0])
    n, _ = normal_tangent(problem, frame, t)
    f = frame.forces[t]
    with pytest.raises(ContactInvariantError, match="tensile"):
        advance(problem, with_force(frame, t, f - 2 * (f @ n) * n), 0.001, velocities)


# --------------------------------------------------------------------------- the bundled examples


@pytest.mark.parametrize("name", ["resist_convex.json", "resist_convex_literal.json"])
def test_bundled_2d_examples_hold_the_invariants_at_every_frame(name):
    """They are recorded with the checks on; checked again here, slip directions included, with the
    velocities each phase uses at that frame (the squeeze's, Algorithm 1's)."""
    scenario = parse_scenario(json.loads((EXAMPLES / name).read_text()))
    model = build_model(scenario)
    nodes = first_contacts(scenario, model.mesh)
    run = run_frictional(scenario, model.mesh, model.reduction, nodes)
    assert run.status == "resisted"
    a = np.array(scenario.adversary.translation)
    sliders = 0
    for phase, record in run.phases:
        problem = run.problems[phase]
        for frame in record.frames:
            if phase == "squeeze":
                velocities = squeeze_direction(scenario, model.reduction, nodes)
            else:
                velocities = stable_resistance_velocities(problem, frame, a / np.linalg.norm(a), "stable")
            check_invariants(problem, frame, velocities)
            sliders += int(frame.sliding.sum())
    assert sliders > 0  # not vacuous: the resistance ends with A's contacts sliding


def _tangential_squeeze(F1: int, F2: int):
    """The §4.4 example's squeeze with the fingers at boundary nodes F1 and F2 (as the planner moves them)."""
    scenario = plan_scenario(load_scenario(Path(__file__).resolve().parents[1] / "examples" / "resist_convex.json"))
    moved = candidate_scenario(scenario, F1, F2)
    model = pristine_model(scenario)
    red, mesh = copy.deepcopy(model.reduction), model.mesh
    nodes = first_contacts(moved, mesh)
    bodies = tuple(Body(n, CircularTip(getattr(moved.fingers, n).tip_radius), getattr(moved.fingers, n).mu) for n in ("F1", "F2"))
    problem = ContactProblem(red, mesh.boundary, bodies)
    centers = np.array([touching_center(mesh.nodes, mesh.boundary, nodes[n], bodies[k].shape.radius) for k, n in enumerate(("F1", "F2"))])
    velocities, length = squeeze_velocities(moved, red, nodes["F1"], nodes["F2"])
    return problem, initial_state(problem, centers, [[nodes["F1"]], [nodes["F2"]]]), length, velocities


def test_a_frame_left_with_one_contact_is_judged_against_its_configurations_force_scale():
    """Fingers at nodes 134 and 5 of the §4.4 disk squeeze almost along its boundary: both contacts slide at
    once and one is released, with forces of round-off size (1e-15 N). The frame with a single contact has no
    interval of its own; it was judged against its own round-off forces (a 3e-15 N 'cone miss' refused the run);
    against the force scale of the configuration its events came from it is valid, and the run ends 'contact lost'."""
    problem, state, length, velocities = _tangential_squeeze(134, 5)
    run = advance(problem, state, length, velocities)
    assert run.stopped == "contact lost"
    assert len(run.state.nodes) < 2 and np.abs(run.state.forces).max(initial=0.0) < 1e-9


def test_a_fold_of_the_sliding_path_is_a_typed_engine_error():
    """Fingers at nodes 20 and 48: the sliders' rate system turns singular inside the squeeze. The planar engine
    has no continuation through a fold; it says so with a NonConvergenceError naming the sliding nodes, not
    numpy's LinAlgError."""
    problem, state, length, velocities = _tangential_squeeze(20, 48)
    with pytest.raises(NonConvergenceError, match="singular .* sliding nodes"):
        advance(problem, state, length, velocities)
