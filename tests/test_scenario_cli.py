import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.scenario import ScenarioError, parse_scenario
from app.solve import build_mesh, first_contacts, solve_scenario
from app.results import RESULT_SCHEMA_VERSION
from solver.mesh3d import distance_to_surface

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def example(name: str) -> dict:
    return json.loads((EXAMPLES / name).read_text())


def test_bundled_example_solves_to_a_balanced_minimum_work_resistance(tmp_path):
    output = tmp_path / "result.json"
    assert main(["solve", str(EXAMPLES / "fixed_contacts.json"), "-o", str(output)]) == 0
    result = json.loads(output.read_text())
    assert result["schema"] == RESULT_SCHEMA_VERSION and result["status"] == "resisted"  # -o writes the summary form
    assert not output.with_suffix(".h5").exists(), "a fixed-contacts result has no frames to store"
    resistance = result["resistance"]
    forces = np.array([resistance["forces"][name] for name in ("F1", "F2", "A")])
    np.testing.assert_allclose(forces.sum(axis=0), 0.0, atol=1e-9)
    d1, d2, a = (np.array(resistance[key]) for key in ("d1", "d2", "a"))
    np.testing.assert_allclose(d1 + d2 + a, 0.0, atol=1e-15)
    # Work done by the fingers: ½ Σ d·f over F1 and F2 (4.2).
    assert resistance["work"] == pytest.approx(0.5 * (d1 @ forces[0] + d2 @ forces[1]), rel=1e-12)
    # The pure squeeze stores no more energy than the stable one (3.16 vs 3.17).
    assert result["squeeze"]["pure"]["energy_per_rho2"] <= result["squeeze"]["stable"]["energy_per_rho2"]


def test_cli_prints_result_to_stdout(capsys):
    assert main(["solve", str(EXAMPLES / "fixed_contacts.json")]) == 0
    assert json.loads(capsys.readouterr().out)["analysis"] == "fixed_contacts"


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda s: s.update(colour="red"), "colour"),
        (lambda s: s["material"].update(nu=0.5), "material.nu"),
        (lambda s: s["material"].update(E=float("nan")), "material.E"),
        (lambda s: s["material"].update(thickness=float("inf")), "material.thickness"),
        (lambda s: s["fingers"]["F1"].update(node=3), "fingers.F1"),
        (lambda s: s["fingers"]["F2"].update(mu=-0.1), "fingers.F2.mu"),
        (lambda s: s["fingers"].pop("F2"), "fingers.F2"),
        (lambda s: s["object"].update(edge_length=0), "object.ellipse.edge_length"),
        (lambda s: s["adversary"].update(kind="sideways"), "adversary.kind"),
        (lambda s: s.update(schema=2), "schema"),
    ],
)
def test_bad_scenarios_are_refused_naming_the_field(edit, field):
    scenario = example("fixed_contacts.json")
    edit(scenario)
    with pytest.raises(ScenarioError) as error:
        parse_scenario(scenario)
    assert str(error.value).startswith(field)


def test_non_finite_json_literal_is_refused():
    text = (EXAMPLES / "fixed_contacts.json").read_text().replace('"E": 2.0e5', '"E": NaN')
    with pytest.raises(ScenarioError, match="material.E"):
        parse_scenario(text)


def test_self_intersecting_outline_is_refused_with_its_field():
    scenario = example("fixed_contacts.json")
    scenario["object"] = {"shape": "polygon", "vertices": [[0, 0], [0.1, 0], [0.1, 0.1], [0.05, -0.05], [0, 0.1]], "edge_length": 0.01}
    with pytest.raises(ScenarioError, match="^object: vertices: the polygon is self-intersecting"):
        solve_scenario(parse_scenario(scenario))


def test_cli_reports_bad_scenario_without_traceback(tmp_path, capsys):
    path = tmp_path / "bad.json"
    path.write_text('{"schema": 1, "object": {}}')
    assert main(["solve", str(path)]) == 2
    message = capsys.readouterr().err
    assert "invalid scenario" in message and "Traceback" not in message and "material" in message


@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (lambda s: s["squeeze"].update(kind="stable"), "squeeze", "takes a depth"),
        (lambda s: s["squeeze"].update(F1=[0.0, 0.0]), "squeeze", "non-zero translation"),
        (lambda s: s["squeeze"].update(F2=[0.0, float("inf")]), "squeeze.F2", "finite"),
        (lambda s: s["adversary"].update(kind="arbitrary"), "adversary", "f2_direction is required"),
        (lambda s: s["adversary"].update(translation=[0.0, 0.0]), "adversary", "non-zero"),
        (
            lambda s: s["solver"].update(step_fraction=0.0) if "solver" in s else s.update(solver={"step_fraction": 0.0}),
            "solver.step_fraction",
            "greater than 0",
        ),
        (lambda s: s["fingers"]["A"].update(tip_radius=-0.02), "fingers.A.tip_radius", "greater than 0"),
        (lambda s: s.update(analysis="frictional", squeeze=None, adversary=None), "scenario", "needs a squeeze"),
    ],
)
def test_bad_frictional_scenarios_are_refused_naming_the_field(edit, field, message):
    scenario = example("resist_convex.json")
    edit(scenario)
    with pytest.raises(ScenarioError) as error:
        parse_scenario(scenario)
    assert str(error.value).startswith(field) and message in str(error.value)


def test_frictional_summary_is_printed_with_output(tmp_path, capsys):
    output = tmp_path / "result.json"
    assert main(["solve", str(EXAMPLES / "resist_convex.json"), "-o", str(output)]) == 0
    printed = capsys.readouterr().out
    result = json.loads(output.read_text())
    assert result["status"] in printed and "resistance:" in printed and "force along translation" in printed


# --------------------------------------------------------------------------- placement: a point is refused beyond tip_radius

SQUARE = {"shape": "polygon", "vertices": [[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]], "edge_length": 0.01}


def square_scenario(point, tip_radius=0.02) -> dict:
    scenario = example("fixed_contacts.json")
    scenario["object"] = SQUARE
    scenario["fingers"]["F1"] = {"point": point, "tip_radius": tip_radius}
    scenario["fingers"]["F2"] = {"point": [0.0, -0.05]}
    scenario["fingers"]["A"] = {"point": [0.05, 0.0]}
    return scenario


def test_a_finger_point_far_from_the_object_is_refused_naming_the_field():
    scenario = example("fixed_contacts.json")
    scenario["fingers"]["F1"]["point"] = [1.0, 0.0]  # 0.938 m beyond the ellipse's vertex at x = 0.062
    with pytest.raises(ScenarioError) as error:
        solve_scenario(parse_scenario(scenario))
    assert str(error.value) == "fingers.F1.point: 0.938 m from the object's boundary (tolerance: tip_radius 0.02 m)"


@pytest.mark.parametrize(
    ("point", "tip_radius", "refused_at"),
    [
        ([0.0, 0.07], 0.02, None),  # exactly tip_radius above the top edge: accepted
        ([0.01, 0.0701], 0.02, "0.0201"),
        ([0.0, 0.03], 0.02, None),  # inside, exactly tip_radius deep
        ([0.0, 0.0299], 0.02, "0.0201"),
        ([0.053, 0.054], 0.005, None),  # beyond a corner: (3, 4) mm from it
        ([0.053, 0.0541], 0.005, "0.00508"),
    ],
)
def test_a_finger_point_is_accepted_up_to_exactly_its_tip_radius_from_the_boundary(point, tip_radius, refused_at):
    scenario = parse_scenario(square_scenario(point, tip_radius))
    mesh = build_mesh(scenario.object)
    if refused_at is None:
        nearest = mesh.boundary[np.argmin(np.linalg.norm(mesh.nodes[mesh.boundary] - point, axis=1))]
        assert first_contacts(scenario, mesh)["F1"] == nearest
    else:
        with pytest.raises(ScenarioError) as error:
            first_contacts(scenario, mesh)
        assert str(error.value) == f"fingers.F1.point: {refused_at} m from the object's boundary (tolerance: tip_radius {tip_radius} m)"


def pickup_example() -> dict:
    return example("pickup_sphere.json")


def test_a_pickup_finger_point_far_from_the_solid_is_refused_before_solving():
    scenario = pickup_example()
    scenario["fingers"]["F2"]["point"] = [0.0, 1.0, 0.0]
    with pytest.raises(ScenarioError) as error:
        solve_scenario(parse_scenario(scenario))
    message = str(error.value)
    assert message.startswith("fingers.F2.point: 0.95") and message.endswith(
        "m from the object's surface at rest (tolerance: tip_radius 0.02 m)"
    )


@pytest.mark.parametrize(("height", "accepted"), [(0.02, True), (0.0201, False), (-0.02, True), (-0.0201, False)])
def test_a_pickup_finger_point_is_accepted_up_to_exactly_its_tip_radius_from_the_surface(height, accepted):
    """A box stands on its bottom face unturned; F1's point is `height` above (or below, inside) the
    middle of its top face, which is the nearest surface there."""
    scenario = pickup_example()
    scenario["object"] = {"shape": "box", "size": [0.06, 0.06, 0.06], "edge_length": 0.01}
    scenario["fingers"]["F1"] = {"point": [0.0, 0.0, 0.03 + height]}
    scenario["fingers"]["F2"] = {"node": 0}
    parsed = parse_scenario(scenario)
    if accepted:
        try:
            solve_scenario(parsed)
        except ScenarioError as error:  # whatever else stops it, not the placement
            assert not str(error).startswith("fingers.F1.point"), error
    else:
        with pytest.raises(ScenarioError, match=r"^fingers\.F1\.point: 0\.0201 m from the object's surface at rest"):
            solve_scenario(parsed)


def test_distance_to_a_triangulated_surface_is_exact_on_faces_edges_and_corners():
    nodes = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    surface = np.array([[0, 1, 2]])
    for point, expected in [
        ((0.2, 0.2, 0.5), 0.5),  # above the face
        ((0.2, 0.2, -0.3), 0.3),  # below it
        ((0.5, -0.4, 0.3), 0.5),  # beside the edge y = 0: (0, 0.4, 0.3) away
        ((-0.3, -0.4, 0.0), 0.5),  # beyond the corner at the origin
        ((1.0, 1.0, 0.0), np.sqrt(0.5)),  # beyond the hypotenuse
    ]:
        assert distance_to_surface(nodes, surface, point) == pytest.approx(expected, rel=1e-12)
