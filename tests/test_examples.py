"""The bundled §4.4 example (thesis Tables 4.1 and 4.2), solved through the scenario pipeline."""

import json
from pathlib import Path

import numpy as np
import pytest

from app.results import parse_result
from app.scenario import parse_scenario
from hardware.calibration import load_calibration
from hardware.facts import load_facts
from hardware.plan import compile_plan
from hardware.trajectory import Trajectory
from app.solve import solve_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def solve(name, **adversary):
    document = json.loads((EXAMPLES / name).read_text())
    document["adversary"].update(adversary)
    return solve_scenario(parse_scenario(document))


@pytest.fixture(scope="module")
def optimal():
    return solve("resist_convex.json")


@pytest.fixture(scope="module")
def arbitrary():
    return solve("resist_convex.json", kind="arbitrary", f2_direction=[0.447, -0.894])


def work_at(result, parameter):
    frames = [frame for frame in result["frames"] if frame["phase"] == "resistance"]
    parameters = [frame["parameter"] for frame in frames]
    return sum(np.interp(parameter, parameters, [frame["work"][name] for frame in frames]) for name in ("F1", "F2"))


def test_every_frame_balances_and_the_document_is_consistent(optimal):
    for frame in optimal["frames"]:
        total = sum(np.array(finger["force"]) for finger in frame["fingers"].values())
        scale = max(np.abs(finger["force"]).max() for finger in frame["fingers"].values()) + 1e-300
        assert np.abs(total).max() <= 1e-8 * scale
        for finger in frame["fingers"].values():
            np.testing.assert_allclose(sum(np.array(c["force"]) for c in finger["contacts"]), finger["force"], atol=1e-12)
    counts = optimal["counts"]
    resistance_events = [e for e in optimal["events"] if e["phase"] == "resistance"]
    assert counts == {kind: sum(e["type"] == kind for e in resistance_events) for kind in "ABCD"}
    assert all(len(points) == sum(name in f["fingers"] for f in optimal["frames"]) for name, points in optimal["trajectories"].items())


def test_table_4_1_analogue_has_the_thesis_signs(optimal):
    """F1 is loaded by the adversary (force along its translation grows), F2 pulls and unloads."""
    force = optimal["force_along_translation"]
    assert 0 < force["F1"]["start"] < force["F1"]["end"]
    assert force["F2"]["start"] < force["F2"]["end"] < 0
    assert optimal["work"]["F1"] > 0 > optimal["work"]["F2"]
    assert optimal["counts"]["C"] >= 1


def test_table_4_2_optimal_does_clearly_less_work_than_the_arbitrary_direction(optimal, arbitrary):
    """Over the whole push both resist: the minimum-work resistance costs 0.018 J against 0.032 J."""
    common = min(r["phases"]["resistance"]["parameter_range"][1] for r in (optimal, arbitrary))
    assert common == pytest.approx(np.linalg.norm([0.0024, 0.0044]))
    assert work_at(arbitrary, common) > 1.5 * work_at(optimal, common) > 0


def test_literal_pre_squeeze_is_the_same_grasp_with_the_fingers_swapped(optimal):
    """§3.4: F1 moving by δ with F2 still equals F2 moving by −δ with F1 still, up to a translation."""
    literal = solve("resist_convex_literal.json")
    force = literal["force_along_translation"]["F1"]
    assert force["start"] < 0 and abs(force["end"]) < abs(force["start"])  # F1, beside A, retreats and unloads
    for ours, theirs in (("F1", "F2"), ("F2", "F1")):
        assert literal["work"][ours] == pytest.approx(optimal["work"][theirs], rel=1e-6)
    blocked = solve("resist_convex_literal.json", kind="arbitrary", f2_direction=[0.447, -0.894])
    assert blocked["status"] == "failed" and "against its given direction" in blocked["reason"]


def test_the_simulated_rig_accepts_the_bundled_example(optimal):
    """The default (simulated) rig is laid out for resist_convex: its trajectory validates as is."""
    trajectory = Trajectory.from_paths(parse_result(optimal).fingertip_paths(), mode="per_interval", speed_m_s=0.005)
    compile_plan(trajectory, load_calibration(), load_facts())


def test_the_straightened_example_keeps_time_by_moving_the_finger_in_stages(optimal):
    """Straightened, F2 creeps while F1 travels: even the Barrett's slowest velocity would finish
    F2's move many times too early, so the finger moves in stages started on schedule."""
    trajectory = Trajectory.from_paths(parse_result(optimal).fingertip_paths(), mode="straightened", speed_m_s=0.01)
    calibration = load_calibration()
    plan = compile_plan(trajectory, calibration, load_facts())
    staged = [s for s in plan.segments if s.barrett and s.barrett.stages > 1]
    assert staged and all(s.barrett.stage_period_s <= calibration.limits.sync_tolerance_for(s.duration_s) for s in staged)
