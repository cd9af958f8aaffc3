"""A written plan in the viewer (issue 17, item 3): its quality map drawn on the object, its candidates listed,
each loaded as its scenario and run to the result the plan ranked; a file that is not a plan refused."""

import json
import time
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.plan import load_plan, read_pair_metrics
from app.plan_view import load_plan_view
from app.viewer.commands import LoadCandidate, LoadPlan, SetView
from tests.viewer.conftest import start_viewer
from tests.viewer.test_session import notifications
from tests.viewer.wire import WireClient

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plan")
    document = json.loads((ROOT / "examples" / "resist_convex.json").read_text())
    document["object"]["edge_length"] = 0.008
    scenario = folder / "coarse.json"
    scenario.write_text(json.dumps(document))
    output = folder / "plan.json"
    assert main(["plan", str(scenario), "--serial", "--top", "3", "--no-figure", "-o", str(output)]) == 0
    return output


def test_the_plans_quality_map_is_each_nodes_least_screened_work(plan_file):
    plan = load_plan_view(plan_file)
    metrics = read_pair_metrics(plan_file)
    best = metrics["pairs/score_class"] == metrics["pairs/score_class"].min()
    for node in np.unique(metrics["pairs/nodes"][best]):
        mine = best & np.any(metrics["pairs/nodes"] == node, axis=1) & np.isfinite(metrics["pairs/work"])
        if mine.any():
            assert plan.node_scores[node] == pytest.approx(1e3 * metrics["pairs/work"][mine].min(), rel=1e-12)
    off = np.setdiff1d(np.arange(len(plan.node_scores)), metrics["pairs/nodes"][best])
    assert np.all(np.isnan(plan.node_scores[off])), "nodes in no best-class pair have no score"
    assert [row.rank for row in plan.candidates] == [0, 1, 2]


def test_a_plan_opens_with_its_quality_map_and_a_candidate_loads_and_runs(tmp_path, plan_file):
    app = start_viewer(tmp_path)
    try:
        session = app.session
        session.submit(LoadPlan(plan_file))
        assert session.wait_idle(30.0)
        plan = session.plan
        assert plan is not None and len(session.panels.candidate.options) == 3
        session.panels.field.value = plan.score_label
        session.submit(SetView())
        assert session.wait_idle()
        shown = session.scene.shown_field
        finite = plan.node_scores[np.isfinite(plan.node_scores)]
        assert shown.spec.unit == "mJ" and shown.smallest == pytest.approx(finite.min()) and shown.largest == pytest.approx(finite.max())
        document = load_plan(plan_file)
        session.panels.candidate.value = session.panels.candidate.options[1]
        session.submit(LoadCandidate(session.panels.candidate_rank()))
        deadline = time.monotonic() + 60.0
        while (session.job is not None or session.model.status == "not solved") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert session.wait_idle(30.0)
        candidate = document.candidates[1]
        assert (session.placements["F1"], session.placements["F2"]) == (candidate.fingers["F1"], candidate.fingers["F2"])
        assert session.model.status == candidate.status, "the candidate's run gives the outcome the plan ranked"
    finally:
        app.stop()


def test_a_file_that_is_not_a_plan_is_refused_and_changes_nothing(tmp_path):
    bogus = tmp_path / "bogus.json"
    bogus.write_text('{"format": "something else"}')
    app = start_viewer(tmp_path)
    tab = WireClient(app.server)
    try:
        session = app.session
        tab.receive()
        before = session.scenario
        session.submit(LoadPlan(bogus))
        assert session.wait_idle()
        bodies = [m["props"]["body"] for m in notifications(tab.receive())]
    finally:
        tab.close()
        app.stop()
    assert session.scenario is before and session.plan is None
    assert any("bogus.json" in body for body in bodies)


def test_a_pickup_plan_opens_and_its_best_candidate_lifts_in_the_viewer(tmp_path):
    output = tmp_path / "pickup-plan.json"
    assert main(["plan", str(ROOT / "examples" / "pickup_sphere.json"), "--serial", "--top", "1", "--no-figure", "-o", str(output)]) == 0
    app = start_viewer(tmp_path)
    try:
        session = app.session
        session.submit(LoadPlan(output))
        assert session.wait_idle(60.0)
        plan = session.plan
        assert plan.analysis == "pickup" and plan.score_unit == "°" and plan.higher_is_better
        finite = plan.node_scores[np.isfinite(plan.node_scores)]
        assert len(finite) > 0 and np.all(finite >= 0) and np.all(finite <= np.degrees(np.arctan(0.8)) + 1e-9), "margins inside atan μ"
        session.submit(LoadCandidate(0))
        deadline = time.monotonic() + 90.0
        while (session.job is not None or session.model.status == "not solved") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert session.wait_idle(30.0)
        assert session.model.status == plan.candidates[0].caption.split(" · ")[2].split(",")[0] == "lifted"
    finally:
        app.stop()
