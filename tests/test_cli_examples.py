"""`softgrasp solve` on every bundled example: exit 0, no traceback, a summary that tells the written status,
the result written as its summary and store (app.store) that load back as the solve's result.

Each example is solved once with `-o` (the pickup takes ~3 s), through `main` in this process (a
traceback would be an exception here); the runs without `-o` reuse those results where a second
solve would only repeat it (see below). Failures are also run as real processes.
"""

import contextlib
import io
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

import app.solve
from app.cli import main, summarize
from app.results import RESULT_SCHEMA_VERSION, parse_result
from app.scenario import parse_scenario
from app.store import load_result, store_path
from solver.contact.engine import NonConvergenceError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.json"))


def softgrasp(*arguments: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *arguments], cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)


@dataclass(frozen=True)
class Run:
    returncode: int
    stdout: str
    stderr: str
    output: Path


def run_main(*arguments: str, output: Path) -> Run:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(arguments))
    return Run(code, out.getvalue(), err.getvalue(), output)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """example name → (the run of `softgrasp solve EXAMPLE -o RESULT`, the written document)."""
    directory = tmp_path_factory.mktemp("results")
    runs = {}
    for path in EXAMPLES:
        output = directory / path.name
        process = run_main("solve", str(path), "-o", str(output), output=output)
        runs[path.name] = (process, json.loads(output.read_text()) if output.exists() else None)
    return runs


def status_line(result: dict) -> str:
    return f"{result.get('name') or 'scenario'} ({result['analysis']}): {result['status']}"


def test_there_is_an_example_of_every_analysis():
    analyses = {parse_scenario(path.read_text()).analysis for path in EXAMPLES}
    assert analyses == {"fixed_contacts", "frictional", "pickup"}


@pytest.mark.parametrize("name", [path.name for path in EXAMPLES])
def test_every_example_solves_with_output_and_summarises_the_written_status(solved, name):
    process, document = solved[name]
    assert process.returncode == 0, process.stderr
    assert "Traceback" not in process.stderr and "Traceback" not in process.stdout
    assert document is not None and document["schema"] == RESULT_SCHEMA_VERSION
    first = process.stdout.splitlines()[0]
    assert first == status_line(document) or first.startswith(status_line(document) + " — ")
    written = f"\nresult written to {process.output}\n"
    if document["analysis"] != "fixed_contacts":  # fixed contacts have no frames, hence no store
        written += f"frames' fields written to {store_path(process.output)}\n"
        assert document["store"]["file"] == f"{process.output.stem}.h5"
    assert process.stdout == summarize(parse_result(document)) + written
    assert summarize(load_result(process.output)) == summarize(parse_result(document))


@pytest.mark.parametrize("name", [path.name for path in EXAMPLES])
def test_every_example_prints_its_result_without_output(solved, name, capsys, monkeypatch):
    """The 2D examples are solved again in-process (0.1–0.3 s each; the engine is deterministic, so
    the status must be the written one); the pickup's result from the -o run is reused so that it is
    not solved twice: what is tested here is the printing path of the CLI."""
    process, document = solved[name]
    if document["analysis"] == "pickup":
        monkeypatch.setattr(app.solve, "solve_result", lambda scenario: load_result(process.output))
    assert main(["solve", str(ROOT / "examples" / name)]) == 0
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    printed = json.loads(captured.out)
    assert printed["status"] == document["status"] and printed["analysis"] == document["analysis"]
    assert printed["schema"] == 1 and "store" not in printed  # self-contained: every frame's fields inline
    assert all("displacements" in frame for frame in printed.get("frames", []))


def test_pickup_summary_tells_lift_phases_and_final_forces(solved):
    process, document = solved["pickup_sphere.json"]
    text = process.stdout
    for phase, summary in document["phases"].items():
        assert f"  {phase}: parameter " in text
        assert ", ".join(f"{kind} {count}" for kind, count in summary["counts"].items()) in text
    assert "lift depth" in text and "release height" in text
    assert "F1 at the end: force" in text and "F2 at the end: force" in text


def test_a_solver_failure_exits_2_with_one_line_naming_it(tmp_path):
    """max_events = 1 makes the engine give up (NonConvergenceError): one line, no traceback."""
    scenario = json.loads((ROOT / "examples" / "resist_convex.json").read_text())
    scenario["solver"] = {"max_events": 1}
    path = tmp_path / "stalls.json"
    path.write_text(json.dumps(scenario))
    process = softgrasp("solve", str(path), "-o", str(tmp_path / "r.json"))
    assert process.returncode == 2 and process.stdout == ""
    assert "Traceback" not in process.stderr and len(process.stderr.splitlines()) == 1
    assert process.stderr.startswith("softgrasp: cannot solve") and "more than 1 events" in process.stderr
    assert not (tmp_path / "r.json").exists()


def test_an_unwrapped_solver_error_exits_2_with_one_line(tmp_path, capsys, monkeypatch):
    def stalls(scenario):
        raise NonConvergenceError("slip equations did not converge\nat parameter 0.1 (node 7)", node=7, event="slide")

    monkeypatch.setattr(app.solve, "solve_result", stalls)
    assert main(["solve", str(ROOT / "examples" / "fixed_contacts.json"), "-o", str(tmp_path / "r.json")]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.splitlines()) == 1
    assert captured.err.startswith("softgrasp: cannot solve") and "NonConvergenceError" in captured.err and "node 7" in captured.err


def test_an_overlapping_tip_exits_2_naming_the_finger(tmp_path):
    from tests.test_invariants2d import notch_scenario

    path = tmp_path / "notch.json"
    path.write_text(json.dumps(notch_scenario(tip_radius=0.02)))
    process = softgrasp("solve", str(path))
    assert process.returncode == 2 and "Traceback" not in process.stderr and len(process.stderr.splitlines()) == 1
    assert "fingers.F1: its tip" in process.stderr and "overlaps the object" in process.stderr
