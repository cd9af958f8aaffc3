"""`softgrasp plan`: the plan document, its pairs' store and figure, the ranked table; a candidate simulated as
`softgrasp solve` would solve it; bad input refused with exit 2 and one line. On the §4.4 set-up meshed coarsely
(48 boundary nodes, simulations of ~0.1 s), serially (tests/test_plan_dask.py runs Dask)."""

import contextlib
import io
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.plan import PlanSettings, candidate_scenario, load_plan, read_pair_metrics, screen_scenario, simulate_candidate
from app.scenario import parse_scenario
from app.solve import solve_result

ROOT = Path(__file__).resolve().parents[1]
COARSE_EDGE = 0.008


def coarse_document() -> dict:
    document = json.loads((ROOT / "examples" / "resist_convex.json").read_text())
    document["object"]["edge_length"] = COARSE_EDGE
    return document


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("plan") / "coarse.json"
    path.write_text(json.dumps(coarse_document()))
    return path


def run(*arguments: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(arguments))
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def planned(scenario_file, tmp_path_factory):
    output = tmp_path_factory.mktemp("out") / "plan.json"
    return run("plan", str(scenario_file), "--serial", "--top", "4", "--fan", "20", "--fan-count", "5", "-o", str(output)), output


def test_plan_writes_the_document_store_and_figure_and_prints_the_ranking(planned):
    (code, out, err), output = planned
    assert code == 0, err
    document = load_plan(output)
    assert len(document.candidates) == 4
    assert [c.rank for c in document.candidates] == [0, 1, 2, 3]
    table = out.splitlines()
    assert table[0].split()[:4] == ["rank", "F1", "F2", "status"]
    for line, candidate in zip(table[1:5], document.candidates):
        assert line.split()[:4] == [str(candidate.rank + 1), str(candidate.fingers["F1"]), str(candidate.fingers["F2"]), candidate.status]
    assert "plan: screened" in err and "plan: simulated 4/4 candidates" in err
    assert document.screening.pairs == 47 * 46 // 2  # 48 boundary nodes, A's excluded, unordered (identical fingers)
    assert document.adversary.fan_count == 5 and all(c.screened.fan_worst is not None for c in document.candidates)
    metrics = read_pair_metrics(output)
    assert metrics["pairs/nodes"].shape == (document.screening.pairs, 2)
    assert metrics["pairs/fan_work"].shape == (document.screening.pairs, 5)
    assert sorted(metrics["pairs/screen_rank"].tolist()) == list(range(document.screening.pairs))
    figure = output.with_suffix(".png")
    assert document.figure == figure.name and figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_ranking_is_by_outcome_then_work_then_screening_rank(planned):
    _, output = planned
    candidates = load_plan(output).candidates
    order = {"resisted": 0, "failed": 1, "error": 2}
    keys = [(order[c.status], np.inf if c.resistance_work is None else c.resistance_work, c.screen_rank) for c in candidates]
    assert keys == sorted(keys)
    assert sorted(c.screen_rank for c in candidates) == [0, 1, 2, 3]  # the best 4 by the score were simulated
    fan_scores = [c.screened.fan_worst for c in sorted(candidates, key=lambda c: c.screen_rank)]
    classes = [c.screened.score_class for c in sorted(candidates, key=lambda c: c.screen_rank)]
    assert all(a <= b for a, b, ca, cb in zip(fan_scores, fan_scores[1:], classes, classes[1:]) if ca == cb)


def test_a_candidate_is_simulated_as_softgrasp_solve_solves_it():
    scenario = parse_scenario(coarse_document())
    screening = screen_scenario(scenario, PlanSettings(top=1))
    candidate = screening.candidates(1)[0]
    outcome = simulate_candidate(screening.scenario, candidate)
    moved = candidate_scenario(scenario, candidate.F1, candidate.F2)
    assert moved.squeeze.kind == "stable" and moved.squeeze.depth == pytest.approx(np.hypot(0.00272, 0.008))
    assert (moved.fingers.F1.node, moved.fingers.F2.node) == (candidate.F1, candidate.F2)
    solved = solve_result(moved)
    assert (outcome.status, outcome.reason) == (solved.status, solved.reason)
    assert outcome.work == pytest.approx(solved.phases["resistance"].work, rel=1e-9, abs=1e-12)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.parametrize(
    "arguments, message",
    [
        (("--band", "y", "1", "2"), "--band y 1 2 is empty: the boundary spans y in"),
        (("--band", "x", "0.04", "1", "--band", "y", "-1", "-0.04"), "is empty"),
        (("--band", "z", "0", "1"), "the axis is x or y"),
        (("--band", "y", "0", "nan-ish"), "invalid --band"),
        (("--top", "100000"), "--top 100000 is larger than the"),
        (("--top", "0"), "--top 0: simulate at least one candidate"),
        (("--fan", "200"), "--fan 200 --fan-count 9: a half angle in [0, 180] degrees"),
    ],
)
def test_bad_input_is_refused_with_one_line(scenario_file, arguments, message):
    code, out, err = run("plan", str(scenario_file), "--serial", *arguments)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and message in err, err


@pytest.mark.parametrize("example", ["fixed_contacts.json"])
def test_scenarios_that_cannot_be_planned_are_refused(example):
    code, _, err = run("plan", str(ROOT / "examples" / example), "--serial")
    assert code == 2 and err.startswith("softgrasp: cannot plan") and err.count("\n") == 1, err


def test_an_unreachable_scheduler_is_refused_within_seconds(scenario_file):
    started = time.perf_counter()
    code, out, err = run("plan", str(scenario_file), "--scheduler", f"tcp://127.0.0.1:{free_port()}")
    assert code == 2 and out == ""
    assert "no Dask scheduler answered at tcp://127.0.0.1:" in err and err.count("\n") == 1, err
    assert "plan: screened" not in err  # refused before any work
    assert time.perf_counter() - started < 15


def test_plan_help_imports_neither_numpy_nor_dask():
    probe = "import sys\nfrom app.cli import main\ntry:\n    main(['plan', '--help'])\nexcept SystemExit:\n    pass\n"
    probe += "print(sorted(m for m in ('numpy', 'scipy', 'distributed', 'dask', 'matplotlib', 'h5py') if m in sys.modules))"
    completed = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0, completed.stderr
    assert "--top K" in completed.stdout and "--scheduler ADDRESS" in completed.stdout
    assert completed.stdout.strip().splitlines()[-1] == "[]"


@pytest.fixture(scope="module")
def pickup_plan(tmp_path_factory):
    output = tmp_path_factory.mktemp("pickup") / "plan.json"
    return run("plan", str(ROOT / "examples" / "pickup_sphere.json"), "--serial", "--top", "3", "-o", str(output)), output


def test_a_pickup_plan_ranks_force_closure_pairs_by_their_simulated_lift(pickup_plan):
    """Every simulated pair is in force closure with the table (Algorithm 2, step 1); lifted ones come first, by lift
    depth; each candidate is the scenario with its fingers moved and squeezing towards each other."""
    from app.pickup import solve_pickup
    from app.plan_pickup import PickupPlanDocument, candidate_pickup_scenario, pristine_solid, read_pickup_pair_metrics
    from app.scenario import load_scenario
    from solver.closure import pickup_force_closure

    (code, out, err), output = pickup_plan
    assert code == 0, err
    document = PickupPlanDocument.model_validate_json(output.read_text())
    metrics = read_pickup_pair_metrics(output)
    assert (
        len(metrics["pairs/nodes"]) == document.screening.pairs
        and int(metrics["pairs/force_closure"].sum()) == document.screening.force_closure
    )
    ranks = metrics["pairs/screen_rank"]
    for candidate in document.candidates:
        row = int(np.flatnonzero(np.all(metrics["pairs/nodes"] == [candidate.fingers["F1"], candidate.fingers["F2"]], axis=1))[0])
        assert ranks[row] == candidate.screen_rank and metrics["pairs/stable_energy"][row] == candidate.screened.stable_energy_per_rho2
    assert (output.parent / document.figure).stat().st_size > 20_000
    assert [c.rank for c in document.candidates] == [0, 1, 2]
    summary = document.screening
    assert summary.pairs == summary.reachable_vertices * (summary.reachable_vertices - 1) // 2
    assert 0 < summary.admissible <= summary.pairs and summary.force_closure <= summary.closure_tested <= 200
    scenario = load_scenario(ROOT / "examples" / "pickup_sphere.json")
    solid = pristine_solid(scenario)
    table = tuple(solid.table_triangle.tolist())
    for candidate in document.candidates:
        fingers = (candidate.fingers["F1"], candidate.fingers["F2"])
        assert pickup_force_closure(solid.mesh, fingers, table, scenario.fingers.mu, scenario.pickup.table_mu).force_closure
        assert min(candidate.screened.squeeze_margin) >= 0, "the squeeze is inside both friction cones"
    lifted = [c for c in document.candidates if c.status == "lifted"]
    assert lifted and all(c.status == "lifted" for c in document.candidates[: len(lifted)])
    assert [c.lift_depth for c in lifted] == sorted(c.lift_depth for c in lifted)
    best = document.candidates[0]
    moved = candidate_pickup_scenario(scenario, solid.mesh.nodes, best.fingers["F1"], best.fingers["F2"])
    np.testing.assert_allclose(np.asarray(moved.pickup.d1), -np.asarray(moved.pickup.d2), atol=1e-15)
    again = solve_pickup(moved)
    assert again.status == "lifted" and again.lift_depth == pytest.approx(best.lift_depth, rel=1e-9), "as softgrasp solve solves it"
    thesis = solve_pickup(scenario)
    assert best.lift_depth < thesis.lift_depth, "the planned grasp lifts with less squeeze than the thesis' placement"
    table_lines = out.splitlines()
    assert table_lines[0].split()[:4] == ["rank", "F1", "F2", "status"] and len(table_lines) >= 4


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (("--fan", "20"), "no adversary"),
        (("--band", "z", "5", "6"), "is empty"),
        (("--top", "100000"), "larger than the"),
    ],
)
def test_bad_pickup_plans_are_refused_with_one_line(arguments, message):
    code, out, err = run("plan", str(ROOT / "examples" / "pickup_sphere.json"), "--serial", *arguments)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and message in err, err
