import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.scenario import ScenarioError, parse_scenario
from app.solve import solve_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def example(name: str) -> dict:
    return json.loads((EXAMPLES / name).read_text())


def test_bundled_example_solves_to_a_balanced_minimum_work_resistance(tmp_path):
    output = tmp_path / "result.json"
    assert main(["solve", str(EXAMPLES / "fixed_contacts.json"), "-o", str(output)]) == 0
    result = json.loads(output.read_text())
    assert result["schema"] == 1 and result["status"] == "resisted"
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
        (lambda s: s["solver"].update(step_fraction=0.0) if "solver" in s else s.update(solver={"step_fraction": 0.0}), "solver.step_fraction", "greater than 0"),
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
