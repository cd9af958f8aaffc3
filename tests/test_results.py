"""The typed results (app.results): every bundled example's result validates against its model and
round-trips through JSON, the `analysis` tag picks the model, malformed documents are refused naming
the field, the published JSON Schema accepts what the solver writes (version 1, fields inline) and the
summaries `softgrasp solve -o` writes (version 2, app.store), and the consumers read the models.

Each example is solved once (the pickup takes a few seconds).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import jsonschema_rs
import pytest
from pydantic import ValidationError

from app.cli import main
from app.results import (
    INLINE_SCHEMA_VERSION,
    RESULT_ADAPTER,
    FixedContactsResult,
    FrictionalResult,
    PickupResult,
    ResultError,
    parse_result,
    result_json_schema,
)
from app.scenario import load_scenario
from app.solve import solve_result
from app.store import write_result
from hardware.errors import TrajectoryFormatError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.json"))
MODELS = {"frictional": FrictionalResult, "pickup": PickupResult, "fixed_contacts": FixedContactsResult}
TEST_RIG = ROOT / "tests" / "hardware" / "data" / "bench_rig.toml"


@pytest.fixture(scope="module")
def results() -> dict:
    """example name → its result, as the solve returns it."""
    return {path.name: solve_result(load_scenario(path)) for path in EXAMPLES}


@pytest.fixture(scope="module")
def documents(results) -> dict:
    """example name → its result document, as `softgrasp solve` prints it and the console stores it (JSON, version 1)."""
    return {name: json.loads(json.dumps(result.model_dump(mode="json"), allow_nan=False)) for name, result in results.items()}


@pytest.mark.parametrize("name", [path.name for path in EXAMPLES])
def test_each_example_validates_against_its_model_and_round_trips(results, documents, name):
    result, document = results[name], documents[name]
    assert isinstance(result, MODELS[document["analysis"]]) and document["schema"] == INLINE_SCHEMA_VERSION
    assert type(result).model_validate(document) == result
    assert parse_result(json.dumps(document)) == result  # model → JSON text → model
    assert parse_result(json.dumps(document, indent=1)).model_dump(mode="json") == document


def test_the_discriminator_picks_the_model(documents):
    analyses = set()
    for document in documents.values():
        model = MODELS[document["analysis"]]
        assert type(RESULT_ADAPTER.validate_python(document)) is model
        analyses.add(document["analysis"])
        for other, wrong in MODELS.items():
            if wrong is not model:
                with pytest.raises(ResultError):  # the tag decides: a document does not pass as another analysis
                    parse_result({**document, "analysis": other})
    assert analyses == set(MODELS)
    with pytest.raises(ResultError, match=r"^analysis: Input tag 'squeeze' found using 'analysis'"):
        parse_result({**documents["resist_convex.json"], "analysis": "squeeze"})
    with pytest.raises(ResultError, match=r"^analysis: Unable to extract tag"):
        parse_result({key: value for key, value in documents["fixed_contacts.json"].items() if key != "analysis"})


def changed(document: dict, change) -> dict:
    copied = copy.deepcopy(document)
    change(copied)
    return copied


@pytest.mark.parametrize(
    ("change", "location", "message"),
    [
        (
            lambda d: d["frames"][3]["fingers"]["F1"].pop("position"),
            ("frictional", "frames", 3, "fingers", "F1", "position"),
            "frames.3.fingers.F1.position: Field required",
        ),
        (
            lambda d: d["frames"][0].update(parameter=float("nan")),
            ("frictional", "frames", 0, "parameter"),
            "frames.0.parameter: Input should be a finite number",
        ),
        (lambda d: d["events"][0].update(finger="F3"), ("frictional", "events", 0, "finger"), "events.0.finger: Input should be"),
        (
            lambda d: d["phases"]["squeeze"]["counts"].pop("C"),
            ("frictional", "phases", "squeeze", "counts", "C"),
            "phases.squeeze.counts.C: Field required",
        ),
        (lambda d: d.update(schema=3), ("frictional", "schema"), "schema: Input should be 1 or 2"),
        (lambda d: d.update(schema=2), ("frictional",), "store: Field required (a version-2 document keeps its frames' fields"),
        (lambda d: d.update(dimension=2), ("frictional", "dimension"), "dimension: Extra inputs are not permitted"),
        (lambda d: d["frames"][2]["events"].append(999), ("frictional",), "frames.2.events: event 999 is not among the 38 events"),
        (lambda d: d["frames"][1]["displacements"].pop(), ("frictional",), "frames.1.displacements: 2039 rows for 2040 mesh nodes"),
        (lambda d: d["trajectories"]["F1"].pop(0), ("frictional",), "trajectories.F1: 32 points for the 33 frames F1 is in"),
        (lambda d: d["trajectories"]["F2"][4].__setitem__(0, 0.0), ("frictional",), "trajectories.F2.4: [0.0, "),
    ],
)
def test_a_malformed_document_is_refused_naming_the_field(documents, change, location, message):
    document = changed(documents["resist_convex.json"], change)
    with pytest.raises(ValidationError) as refused:
        RESULT_ADAPTER.validate_python(document)
    assert refused.value.errors()[0]["loc"] == location
    with pytest.raises(ResultError) as named:
        parse_result(json.dumps(document))
    assert str(named.value).startswith(message), str(named.value)


def test_documents_that_are_not_results_are_refused_in_one_line():
    for text, message in (("{not json", "result: Invalid JSON"), ("[]", "result: Input should be an object"), ("{}", "analysis: ")):
        with pytest.raises(ResultError, match=f"^{message}"):
            parse_result(text)


def test_fixed_contacts_write_their_resistance_only_when_resisted(documents):
    document = documents["fixed_contacts.json"]
    assert document["status"] == "resisted" and "resistance" in document
    unresisted = {key: value for key, value in document.items() if key != "resistance"} | {"status": "not_resistible"}
    assert "resistance" not in parse_result(unresisted).model_dump(mode="json")
    with pytest.raises(ResultError, match="resistance: a 'not_resistible' result has no resistance"):
        parse_result({**document, "status": "not_resistible"})


def test_the_published_json_schema_validates_the_documents_the_solver_writes(documents):
    schema, definitions = result_json_schema()
    validator = jsonschema_rs.validator_for({**schema, "$defs": definitions})
    for name, document in documents.items():
        assert validator.is_valid(document), (name, next(iter(validator.iter_errors(document)), None))
    assert {"FrictionalResult", "PickupResult", "FixedContactsResult", "FrictionalFrame", "PickupFrame", "LiftTest"} <= set(definitions)
    resist = documents["resist_convex.json"]
    assert not validator.is_valid(changed(resist, lambda d: d["frames"][3]["fingers"]["F1"].pop("position")))
    assert not validator.is_valid({**resist, "analysis": "pickup"})
    assert not validator.is_valid({**resist, "unknown": 1})


def test_the_published_json_schema_validates_the_summaries_softgrasp_solve_writes(results, tmp_path):
    """Version 2 (`softgrasp solve -o`, app.store): the frames without their fields, a `store` naming the file."""
    schema, definitions = result_json_schema()
    validator = jsonschema_rs.validator_for({**schema, "$defs": definitions})
    for name, result in results.items():
        path = tmp_path / name
        write_result(result, path)
        summary = json.loads(path.read_text())
        assert summary["schema"] == 2 and validator.is_valid(summary), (name, next(iter(validator.iter_errors(summary)), None))
        assert all("displacements" not in frame for frame in summary.get("frames", []))
    assert "StoreReference" in definitions


def test_the_fingertip_paths_are_the_frames_with_both_driven_fingers(results):
    frictional, pickup = results["resist_convex.json"], results["pickup_sphere.json"]
    paths = frictional.fingertip_paths()
    assert paths.motion == "planar" and paths.frames == tuple(range(len(frictional.frames)))
    assert paths.f1_m.tolist() == [list(point) for point in frictional.trajectories["F1"]]
    assert paths.parameters == tuple(frame.parameter for frame in frictional.frames)
    paths = pickup.fingertip_paths()
    with_fingers = [k for k, frame in enumerate(pickup.frames) if frame.phase != "rest"]
    assert paths.motion == "pickup" and paths.frames == tuple(with_fingers) and len(paths.parameters) == len(pickup.frames)
    assert paths.f2_m.tolist() == [list(point) for point in pickup.trajectories["F2"]]
    with pytest.raises(TrajectoryFormatError, match="fixed_contacts result has no trajectories"):
        results["fixed_contacts.json"].fingertip_paths()


def test_a_pickup_document_must_agree_with_itself(documents):
    pickup = documents["pickup_sphere.json"]
    shifted = changed(pickup, lambda d: d["trajectories"]["F1"].append(d["trajectories"]["F1"].pop(0)))
    with pytest.raises(ResultError, match=r"^trajectories\.F1\.0: .* is not F1's position"):
        parse_result(shifted)
    first = next(k for k, frame in enumerate(pickup["frames"]) if "F2" in frame["bodies"])

    def lonely(document):  # F2 leaves frame `first + 1`, and its trajectory that point
        del document["frames"][first + 1]["bodies"]["F2"]
        del document["trajectories"]["F2"][1]

    with pytest.raises(TrajectoryFormatError, match=f"frame {first + 1} has F1 but not the other driven finger"):
        parse_result(changed(pickup, lonely)).fingertip_paths()
    with pytest.raises(ResultError, match=r"^frames\.0\.phase: 'rest' has no summary in phases"):
        parse_result(changed(pickup, lambda d: d["phases"].pop("rest")))


def test_rig_check_refuses_a_malformed_result_file_in_one_line_naming_the_field(documents, tmp_path, capsys):
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps(changed(documents["resist_convex.json"], lambda d: d["frames"][3]["fingers"]["F1"].pop("position"))))
    assert main(["rig", "check", "--rig", str(TEST_RIG), "--emulate", "--result", str(broken)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"result {broken}: frames.3.fingers.F1.position: Field required" in err
    fixed = tmp_path / "fixed.json"
    fixed.write_text(json.dumps(documents["fixed_contacts.json"]))
    assert main(["rig", "check", "--rig", str(TEST_RIG), "--emulate", "--result", str(fixed)]) == 2
    assert "has no trajectories" in capsys.readouterr().err
