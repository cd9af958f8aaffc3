"""Algorithm 2 (thesis §5.4–5.5): mechanics of the 3D event engine, rest, lift tests, pickup, scenario."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.pickup import contact_triangles, pickup_result
from app.scenario import PickupScenario, ScenarioError, load_scenario, parse_scenario
from solver.contact.held import contact_solution
from solver.contact.solid import advance_solid, slip_opposition
from solver.contact.solid_state import SolidProblem
from solver.fem import GRAVITY
from solver.mesh3d import sphere_mesh
from solver.pickup import (
    PickupParameters,
    lift_test,
    pick_up,
    place_fingers,
    resting_configuration,
    resting_solid,
    table_body,
)

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "pickup_sphere.json"
RADIUS, MASS, E, NU, MU = 0.05, 0.42, 5e4, 0.03, 0.8


@pytest.fixture(scope="module")
def thesis_run():
    """The §5.5 example end to end with the thesis' lift test (|P|/|C| < η): scenario, result and result document."""
    scenario = load_scenario(EXAMPLE)
    assert isinstance(scenario, PickupScenario)
    solid = resting_solid(sphere_mesh(RADIUS), E, NU, MASS)
    plan, fingers = scenario.pickup, scenario.fingers
    parameters = PickupParameters(
        finger_points=(fingers.F1.point, fingers.F2.point),
        tip_radius=fingers.tip_radius,
        mu_finger=fingers.mu,
        mu_table=plan.table_mu,
        d1=plan.d1,
        d2=plan.d2,
        s=plan.s,
        max_depth=plan.max_depth,
        eta=plan.eta,
        lift_height=plan.lift_height,
        lift_criterion="count",
        placement=fingers.placement,
    )
    result = pick_up(solid, parameters)
    return scenario, solid, parameters, result, pickup_result(scenario, result).model_dump(mode="json")


def all_frames(result):
    for phase, run in result.phases.items():
        bodies = result.bodies if phase != "rest" else (result.bodies[2],)
        for frame in run.frames:
            yield phase, bodies, frame


def test_status_and_thesis_quantities(thesis_run):
    _, solid, parameters, result, document = thesis_run
    assert result.closure.force_closure
    assert result.status == "lifted", result.reason
    assert 0 < result.lift_depth < parameters.max_depth
    assert 0 < result.release_height < parameters.lift_height
    # Thesis: 3 triangles at rest, 4 on F1 and 5 on the table at ρ = 0.013 (a coarse, large-strain run).
    assert document["summary"]["rest"]["contact_triangles"] == 4
    at = document["summary"]["squeeze"]["rho=0.013"]
    assert (at["F1"]["contact_triangles"], at["table"]["contact_triangles"]) == (6, 11)
    assert document["status"] == "lifted" and document["lift_depth"] == result.lift_depth


COARSE_RESOLUTION = 150
"""A coarse sphere of the §5.5 set-up on which the squeeze used to end in NonConvergenceError (a table
node whose slip would reverse as soon as it started, coupled to a fingertip node's onset: stick/slip
cycling at ρ ≈ 0.0187); the rate problem is now solved as a complementarity problem."""


@pytest.fixture(scope="module")
def coarse_run(thesis_run):
    _, _, parameters, _, _ = thesis_run
    solid = resting_solid(sphere_mesh(RADIUS, COARSE_RESOLUTION), E, NU, MASS)
    return solid, pick_up(solid, replace(parameters, lift_criterion="area"))


@pytest.fixture(params=["thesis", "coarse"])
def any_run(request):
    if request.param == "thesis":
        _, solid, _, result, _ = request.getfixturevalue("thesis_run")
        return solid, result
    return request.getfixturevalue("coarse_run")


def test_coarse_sphere_runs_to_a_status_through_coupled_cascades(coarse_run):
    """The squeeze reaches its limit; on the way, single instants change several nodes' friction modes together."""
    solid, result = coarse_run
    assert result.status == "too_deep"
    squeeze = result.phases["squeeze"]
    assert squeeze.state.parameter == pytest.approx(0.025)
    coupled = 0
    for indices in squeeze.frame_events:
        kinds = [squeeze.events[k] for k in indices if squeeze.events[k].type in "CDR"]
        if len({(e.node, e.type) for e in kinds}) >= 2 and len({e.node for e in kinds}) >= 2:
            coupled += 1
    assert coupled >= 1


def test_equilibrium_with_gravity_at_every_frame(any_run):
    """Σ f + λ Σ G = 0 and Σ X × f + λ Σ X × G = 0 (moments about the origin, rest positions)."""
    solid, result = any_run
    weight = solid.load.reshape(-1, 3)
    X = solid.mesh.nodes
    scale = MASS * GRAVITY
    count = 0
    for _, _, frame in all_frames(result):
        lam = frame.load_factor
        force = frame.forces.sum(axis=0) + lam * weight.sum(axis=0)
        moment = np.cross(X[frame.nodes], frame.forces).sum(axis=0) + lam * np.cross(X, weight).sum(axis=0)
        assert np.abs(force).max() <= 1e-8 * scale
        assert np.abs(moment).max() <= 1e-8 * scale * RADIUS
        count += 1
    assert count >= 15


def test_coulomb_on_tips_and_table_at_every_frame(any_run):
    """Compressive; sticking inside the cone; sliding on it (|f_t| = μ f_n) and opposite the slip velocity."""
    solid, result = any_run
    tolerance = 1e-7 * MASS * GRAVITY
    sliders = 0
    for phase, bodies, frame in all_frames(result):
        problem = SolidProblem(solid.reduction, solid.mesh.surface_nodes, bodies, solid.load)
        for t, node in enumerate(frame.nodes):
            shape, mu = bodies[frame.body[t]].shape, bodies[frame.body[t]].mu
            normal = shape.normal(frame.relative[t][None])[0]
            f_n = frame.forces[t] @ normal
            f_t = np.linalg.norm(frame.forces[t] - f_n * normal)
            assert f_n >= -tolerance, (phase, node)
            if frame.slip_dofs[t] == 0:
                assert f_t <= mu * f_n + tolerance, (phase, node)
            else:
                assert abs(f_t - mu * f_n) <= tolerance, (phase, node)
        opposition = slip_opposition(problem, frame)
        sliders += len(opposition)
        assert np.all(opposition >= 1 - 1e-9)
    assert sliders > 10


def test_no_penetration_of_plane_or_tips(any_run):
    """No surface node inside the plane or a tip beyond the engine's contact tolerance, 1e-9 of the solid's size."""
    solid, result = any_run
    surface = solid.mesh.surface_nodes
    tolerance = 1e-9 * 2 * RADIUS
    for phase, bodies, frame in all_frames(result):
        points = solid.mesh.nodes[surface] + frame.displacements[surface]
        for k, body in enumerate(bodies):
            gaps = body.shape.gap(points - frame.centers[k])
            assert gaps.min() >= -tolerance, (phase, body.name, frame.parameter)
        table = len(bodies) - 1
        touching = frame.nodes[frame.body == table]
        on_plane = solid.mesh.nodes[touching, 2] + frame.displacements[touching, 2] - frame.centers[table, 2]
        assert np.abs(on_plane).max(initial=0.0) <= tolerance


def test_resting_configuration_carries_the_weight(thesis_run):
    _, solid, _, result, _ = thesis_run
    rest = result.phases["rest"].state
    assert rest.load_factor == pytest.approx(1.0, abs=1e-12)
    f_z = rest.forces[:, 2]
    f_t = np.linalg.norm(rest.forces[:, :2], axis=1)
    assert np.all(f_z > 0)
    assert np.all(f_t <= MU * f_z * (1 + 1e-9))
    assert f_z.sum() == pytest.approx(MASS * GRAVITY, rel=1e-10)
    assert len(rest.nodes) > 3  # grew from the triangle


def test_lift_tests_follow_the_threshold(thesis_run):
    _, _, parameters, result, document = thesis_run
    tests = result.lift_tests
    assert tests[-1].passed and tests[-1].parameter == result.lift_depth
    assert all(not t.passed for t in tests[:-1])
    for test in tests:
        if test.contacts >= 3 and "underconstrained" not in test.reason:
            assert test.criterion == "count" and test.contact_area > 0
            assert test.passed == (test.sliding / test.contacts < parameters.eta)
    assert "fewer than three" in tests[0].reason  # the first configuration: one node per finger
    assert [t["passed"] for t in document["lift_tests"]] == [t.passed for t in tests]


def test_lift_test_decision_moves_with_eta(thesis_run):
    _, solid, parameters, result, _ = thesis_run
    from solver.pickup import grasp_problem

    problem = grasp_problem(solid, parameters)
    state = result.phases["squeeze"].state
    areas = solid.surface_areas
    for criterion in ("area", "count"):
        base = lift_test(problem, state, parameters.eta, areas, criterion)
        assert base.contacts >= 3 and base.sliding > 0 and base.criterion == criterion
        assert lift_test(problem, state, base.ratio + 1e-9, areas, criterion).passed
        assert not lift_test(problem, state, base.ratio, areas, criterion).passed
    by_area, by_count = (lift_test(problem, state, parameters.eta, areas, criterion) for criterion in ("area", "count"))
    assert by_area.nodes == by_count.nodes and by_area.sliding == by_count.sliding  # the same contacts, two measures
    assert by_area.ratio == pytest.approx(by_area.sliding_area / by_area.contact_area)
    assert by_count.ratio == pytest.approx(by_count.sliding / by_count.contacts)


def test_lifted_solid_hangs_on_the_fingers(thesis_run):
    _, solid, _, result, _ = thesis_run
    carried = result.phases["carry"].state
    assert not np.any(carried.body == 2)
    lowest = (solid.mesh.nodes[:, 2] + carried.displacements[:, 2]).min()
    assert lowest > solid.table_height + 0.5 * (carried.parameter - result.release_height)
    assert carried.forces.sum(axis=0)[2] == pytest.approx(MASS * GRAVITY, rel=1e-9)
    assert not carried.all_sliding(0) and not carried.all_sliding(1)


# --------------------------------------------------------------------------- small meshes


@pytest.fixture(scope="module")
def small_solid():
    return resting_solid(sphere_mesh(RADIUS, 150), E, 0.3, MASS)


def test_event_location_is_exact(small_solid):
    """Stop the gravity ramp just before and just after each new plane contact (event A)."""
    run = resting_configuration(small_solid, 10.0)
    problem = SolidProblem(small_solid.reduction, small_solid.mesh.surface_nodes, (table_body(10.0),), small_solid.load)
    start = run.frames[0]
    for event in [e for e in run.events if e.type == "A" and e.parameter > 0][:2]:
        gaps = []
        for offset in (1e-7, 2e-7):
            before = advance_solid(problem, start, event.parameter - offset, np.zeros((1, 3)), load_rate=1.0).state
            assert event.node not in before.nodes
            solution = contact_solution(problem, before)
            gaps.append(solution.free_points[solution.free_nodes == event.node][0, 2] - small_solid.table_height)
        after = advance_solid(problem, start, event.parameter + 1e-7, np.zeros((1, 3)), load_rate=1.0).state
        assert event.node in after.nodes
        # The gap closes linearly at exactly λ_A: twice as far before, twice the gap.
        assert 0 < gaps[0] < 1e-6 * RADIUS
        assert gaps[1] / gaps[0] == pytest.approx(2.0, rel=1e-4)


def test_agrees_with_brute_force_load_increments(small_solid):
    """Sticking rest (μ_P = 10): event-driven vs 400 fixed load increments with contact add/release."""
    mu = 10.0
    run = resting_configuration(small_solid, mu)
    problem = SolidProblem(small_solid.reduction, small_solid.mesh.surface_nodes, (table_body(mu),), small_solid.load)
    state = run.frames[0]
    height = small_solid.table_height
    for lam in np.linspace(0, 1, 401)[1:]:
        from dataclasses import replace

        state = replace(state, load_factor=float(lam))
        for _ in range(20):
            solution = contact_solution(problem, state)
            below = solution.free_nodes[solution.free_points[:, 2] < height]
            pulling = solution.forces[:, 2] < 0
            if len(below) == 0 and not np.any(pulling):
                break
            keep = ~pulling
            points = solution.free_points[np.isin(solution.free_nodes, below)]
            relative = np.vstack([state.relative[keep], points - state.centers[0]])
            relative[:, 2] = 0.0
            nodes = np.concatenate([state.nodes[keep], below])
            state = replace(
                state,
                nodes=nodes,
                body=np.zeros(len(nodes), dtype=np.int64),
                slip_dofs=np.zeros(len(nodes), dtype=np.int64),
                slip_basis=np.zeros((len(nodes), 2, 3)),
                relative=relative,
                forces=np.zeros((len(nodes), 3)),
            )
        state = replace(state, forces=contact_solution(problem, state).forces)
    event = run.state
    assert sorted(state.nodes.tolist()) == sorted(event.nodes.tolist())
    order = np.argsort(state.nodes)
    reference = event.forces[np.argsort(event.nodes)]
    assert np.abs(state.forces[order] - reference).max() <= 0.01 * MASS * GRAVITY


@pytest.mark.parametrize("resolution, bound", [(800, 0.15), (1600, 0.05)])
def test_hertz_sphere_on_the_plane(resolution, bound):
    """Elastic sphere on the rigid plane under its own weight P = mg, a/R ≈ 0.13: a = (3PR/(4E*))^(1/3).

    ν = 0.45 makes the rigid–elastic contact nearly uncoupled (Dundurs β ≈ 0.09), so a sticking
    contact (μ = 10) is close to Hertz's frictionless one. The contact radius is that of the
    outermost contact node about the centre of mass; h is the surface spacing.
    """
    nu, mass = 0.45, 0.05
    solid = resting_solid(sphere_mesh(RADIUS, resolution), E, nu, mass)
    rest = resting_configuration(solid, 10.0).state
    positions = solid.mesh.nodes + rest.displacements
    radius = np.linalg.norm(positions[rest.nodes, :2] - solid.mesh.center_of_mass()[:2], axis=1).max()
    hertz = (3 * mass * GRAVITY * RADIUS / (4 * E / (1 - nu**2))) ** (1 / 3)
    spacing = np.sqrt(8 * np.pi / np.sqrt(3) / resolution) * RADIUS
    assert abs(radius - hertz) <= spacing
    assert abs(radius - hertz) <= bound * hertz


def test_surface_placement_is_the_same_grasp_on_every_mesh():
    """'surface' placement puts the tips of the §5.5 finger points at the same place on the 328- and
    the 1,000-vertex sphere (within 1 mm: what the resting pose's turn and the faceting leave),
    touching the faceted surface without overlap; 'node' placement moves them with the nearest nodes,
    here by more than 2 mm."""
    points = np.array([(-0.00756, -0.0416, 0.0135), (-0.0110, 0.0529, 0.0141)])
    placed = {}
    for resolution, coarsening in ((328, 2.0), (1000, 1.0)):
        solid = resting_solid(sphere_mesh(RADIUS, resolution, interior_coarsening=coarsening), E, NU, MASS)
        rest = resting_configuration(solid, MU).state
        surface = solid.mesh.surface_nodes
        nodes = tuple(int(surface[np.argmin(np.linalg.norm(solid.mesh.nodes[surface] - p, axis=1))]) for p in points)
        placed[resolution] = {"surface": place_fingers(solid, rest, nodes, 0.02, points), "node": place_fingers(solid, rest, nodes, 0.02)}
        deformed = solid.mesh.nodes + rest.displacements
        for center in placed[resolution]["surface"]:
            gaps = np.linalg.norm(deformed[surface] - center, axis=1) - 0.02
            assert gaps.min() >= 0.0 and gaps.min() < 0.1 * np.sqrt(4 * np.pi * RADIUS**2 / resolution)
    moved = {kind: np.linalg.norm(placed[328][kind] - placed[1000][kind], axis=1).max() for kind in ("surface", "node")}
    assert moved["surface"] < 1e-3 and moved["node"] > 2e-3


def test_no_force_closure_and_too_deep(small_solid):
    base = dict(tip_radius=0.01, mu_finger=0.8, mu_table=0.8, d1=(0, 1, 0), d2=(0, -1, 0), lift_height=0.01)
    same_side = PickupParameters(finger_points=((0.0, 0.0, 0.05), (0.01, 0.0, 0.049)), **{**base, "mu_finger": 0.01})
    assert pick_up(small_solid, same_side).status == "no_force_closure"
    opposite = PickupParameters(finger_points=((0.0, -0.05, 0.0), (0.0, 0.05, 0.0)), max_depth=0.001, **base)
    result = pick_up(small_solid, opposite)
    assert result.status == "too_deep" and result.lift_depth is None
    assert result.phases["squeeze"].state.parameter == pytest.approx(0.001)


def test_contact_triangles_counts_full_faces():
    surface = np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4]])
    assert contact_triangles(surface, np.array([0, 1, 2, 3])) == 2
    assert contact_triangles(surface, np.array([0, 1])) == 0


def test_pickup_scenario_validation_names_the_field():
    document = {
        "schema": 1,
        "analysis": "pickup",
        "object": {"shape": "sphere", "radius": 0.05},
        "material": {"E": 5e4, "nu": 0.03, "mass": 0.42},
        "fingers": {"F1": {"point": [0, -0.05, 0]}, "F2": {"node": 3}, "tip_radius": 0.02, "mu": 0.8},
        "pickup": {"d1": [0, 1, 0], "d2": [0, -1, 0], "max_depth": 0.02, "lift_height": 0.02, "table_mu": 0.8},
    }
    scenario = parse_scenario(document)
    assert isinstance(scenario, PickupScenario) and scenario.pickup.eta == 0.2
    with pytest.raises(ScenarioError, match="pickup.eta"):
        parse_scenario({**document, "pickup": {**document["pickup"], "eta": 0}})
    with pytest.raises(ScenarioError, match="fingers.F1"):
        parse_scenario({**document, "fingers": {**document["fingers"], "F1": {}}})
    with pytest.raises(ScenarioError, match="material.mass"):
        parse_scenario({**document, "material": {"E": 5e4, "nu": 0.03}})


def test_solve_scenario_dispatches_pickup_and_the_document_is_json():
    import json

    from app.solve import solve_scenario

    scenario = parse_scenario(
        {
            "schema": 1,
            "analysis": "pickup",
            "object": {"shape": "sphere", "radius": 0.05, "resolution": 150},
            "material": {"E": 5e4, "nu": 0.3, "mass": 0.42},
            "fingers": {"F1": {"point": [0, -0.05, 0]}, "F2": {"point": [0, 0.05, 0]}, "tip_radius": 0.01, "mu": 0.8},
            "pickup": {"d1": [0, 1, 0], "d2": [0, -1, 0], "max_depth": 0.001, "lift_height": 0.01, "table_mu": 0.8},
        }
    )
    document = json.loads(json.dumps(solve_scenario(scenario), allow_nan=False))
    assert document["analysis"] == "pickup" and document["status"] == "too_deep"
    assert [f["phase"] for f in document["frames"]][0] == "rest"
    frame = document["frames"][-1]
    assert set(frame["bodies"]) == {"F1", "F2", "table"}
    assert len(frame["displacements"]) == document["mesh"]["counts"]["nodes"]
    assert document["trajectories"]["F1"][-1][1] == pytest.approx(document["trajectories"]["F1"][0][1] + 0.001)
