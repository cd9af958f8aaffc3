"""The workcell model, the approach and retract geometry, F1/F2 synchrony, the speed scale and the
retract after an abort: geometry and arithmetic of the compiled plans, no devices."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.scenario import load_scenario
from app.solve import solve_result
from conftest import TEST_RIG, small_paths
from hardware.adept.simple_message import CobraPose
from hardware.calibration import KeepOutBox, RigCalibration, load_calibration, parse_calibration
from hardware.errors import ConfigurationError, TrajectoryValidationError
from hardware.plan import (
    SYNCHRONY,
    ExecutionPlan,
    PlannedSegment,
    compile_plan,
    compile_retract,
    fingertips_base_mm,
    stage_exchange_s,
)
from hardware.trajectory import FingertipPaths, Trajectory

ROOT = Path(__file__).resolve().parents[2]
RIG_FILES = {
    ROOT / "hardware" / "rigs" / "simulated.toml": "simulated",
    ROOT / "hardware" / "rigs" / "pickup.toml": "simulated",
    TEST_RIG: "test",
}


@pytest.fixture(scope="module")
def resist_convex() -> FingertipPaths:
    return solve_result(load_scenario(ROOT / "examples" / "resist_convex.json")).fingertip_paths()


@pytest.fixture
def offset_home(calibration: RigCalibration) -> RigCalibration:
    """The bench with home 50 mm off the trajectory's start in x and y, so that the approach translates."""
    return replace(calibration, home=replace(calibration.home, flange_base_mm=(350.0, 50.0, 300.0)))


def with_workcell(calibration: RigCalibration, **changes) -> RigCalibration:
    return replace(calibration, workcell=replace(calibration.workcell, **changes))


def plan_for(calibration, facts, paths=None, speed_m_s=0.01, **kwargs) -> ExecutionPlan:
    return compile_plan(Trajectory.from_paths(paths or small_paths(), speed_m_s=speed_m_s), calibration, facts, **kwargs)


def refused(calibration, facts, paths=None, speed_m_s=0.01, **kwargs) -> TrajectoryValidationError:
    with pytest.raises(TrajectoryValidationError) as info:
        plan_for(calibration, facts, paths, speed_m_s, **kwargs)
    return info.value


def arm_direction(step: PlannedSegment) -> str:
    """'vertical' or 'horizontal' (or 'diagonal', which no approach or retract leg may be)."""
    delta = np.subtract(step.cobra.target.as_tuple()[:3], step.cobra.start.as_tuple()[:3])
    if np.allclose(delta[:2], 0.0, atol=1e-9):
        return "vertical"
    return "horizontal" if abs(delta[2]) < 1e-9 else "diagonal"


def names(steps) -> list[str]:
    return [step.name for step in steps]


# --- purpose and workcell in the rig file -------------------------------------------------------


@pytest.mark.parametrize(("path", "purpose"), RIG_FILES.items(), ids=lambda v: getattr(v, "name", v))
def test_every_rig_file_states_its_purpose(path, purpose):
    assert load_calibration(path).purpose == purpose


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.pop("purpose"), "lacks the top-level 'purpose'"),
        (lambda d: d.update(purpose="production"), "'purpose' must be one of"),
        (lambda d: d.pop("workcell"), "lacks 'workcell'"),
        (lambda d: d["workcell"].pop("safe_z_base_mm"), "lacks 'safe_z_base_mm'"),
        (lambda d: d["workcell"].update(approach="diagonal"), "approach must be one of"),
        (lambda d: d["workcell"].update(table_z="95"), "unknown keys"),
        (lambda d: d["workcell"]["keep_out"][0].update(min_mm=[700.0, 0.0, 0.0]), "must be below max_mm"),
        (lambda d: d["workcell"]["keep_out"].append(dict(d["workcell"]["keep_out"][0])), "names must be unique"),
        (lambda d: d["limits"].pop("sync_tolerance_s"), "sync_tolerance_s"),
    ],
)
def test_a_broken_purpose_or_workcell_is_refused(change, message):
    data = tomllib.loads(TEST_RIG.read_text())
    change(data)
    with pytest.raises(ConfigurationError, match=message):
        parse_calibration(data, "broken")


def test_purpose_and_workcell_are_part_of_the_calibration_and_plan_hash(calibration, facts):
    plan = plan_for(calibration, facts)
    box = KeepOutBox("post", (100.0, 100.0, 0.0), (120.0, 120.0, 400.0))
    for changed in (
        replace(calibration, purpose="real"),
        with_workcell(calibration, keep_out=(box,)),
        with_workcell(calibration, fingertip_clearance_mm=3.0),
    ):
        other = plan_for(changed, facts)
        assert other.calibration_sha256 != plan.calibration_sha256 and other.sha256 != plan.sha256


# --- approach and retract geometry --------------------------------------------------------------


def test_translate_then_descend_finger_first_then_across_at_safe_z_then_down(offset_home, facts):
    plan = plan_for(offset_home, facts)
    home, start = plan.home_pose, plan.segments[0].cobra.start
    assert names(plan.approach) == ["approach: finger to start", "approach: translate", "approach: descend"]
    finger, across, down = plan.approach
    # the finger moves alone, from its home counts, before the arm leaves home
    assert finger.cobra is None and finger.barrett.start_counts == offset_home.home.finger_counts == plan.home_counts
    assert finger.barrett.counts == plan.start_counts
    assert across.barrett is None and down.barrett is None
    assert across.cobra.start == home and arm_direction(across) == "horizontal"
    assert across.cobra.target.z_mm == offset_home.workcell.safe_z_base_mm
    assert arm_direction(down) == "vertical" and down.cobra.target == start and start.z_mm < home.z_mm
    assert names(plan.retract) == ["release: open to home", "return: rise", "return: translate"]
    release, up, back = plan.retract
    assert release.cobra is None and release.barrett.counts == plan.home_counts
    assert [arm_direction(up), arm_direction(back)] == ["vertical", "horizontal"]
    assert up.cobra.start == plan.segments[-1].cobra.target and back.cobra.target == home


def test_descend_then_translate_goes_down_at_home_then_across(offset_home, facts):
    plan = plan_for(with_workcell(offset_home, approach="descend-then-translate"), facts)
    assert names(plan.approach) == ["approach: finger to start", "approach: descend", "approach: translate"]
    _, down, across = plan.approach
    assert (arm_direction(down), arm_direction(across)) == ("vertical", "horizontal")
    assert down.cobra.start == plan.home_pose and across.cobra.target == plan.segments[0].cobra.start
    # the return retraces it: across at the end's height, then up into home
    assert names(plan.retract) == ["release: open to home", "return: translate", "return: rise"]
    assert [arm_direction(s) for s in plan.retract[1:]] == ["horizontal", "vertical"]
    assert plan.retract[-1].cobra.target == plan.home_pose


def test_a_safe_z_above_home_adds_the_rise_and_the_final_descent(offset_home, facts):
    plan = plan_for(with_workcell(offset_home, safe_z_base_mm=350.0), facts)
    assert names(plan.approach)[1:] == ["approach: rise", "approach: translate", "approach: descend"]
    assert names(plan.retract)[1:] == ["return: rise", "return: translate", "return: descend"]
    assert {s.cobra.target.z_mm for s in plan.approach if s.cobra and arm_direction(s) == "horizontal"} == {350.0}
    assert all(arm_direction(s) != "diagonal" for s in plan.steps if s.cobra and s.phase != "segment")


def test_a_keep_out_box_across_the_translation_is_refused_naming_the_step(offset_home, facts):
    # the translation from (350, 50) to (400, 0) at z 300 crosses (375, 25)
    box = KeepOutBox("cable duct", (370.0, 20.0, 280.0), (380.0, 30.0, 320.0))
    error = refused(with_workcell(offset_home, keep_out=(box,)), facts)
    assert [(v.limit, v.finger) for v in error.violations] == [("keep-out", "F1")] * 2
    there, back = (v.detail for v in error.violations)
    # the first sampled points inside (1 mm apart; the return starts above the end, x 404)
    assert there.startswith("approach: translate: the flange at (370.4, 29.6, 300.0) mm, 41% along the step")
    assert back.startswith("return: translate: the flange at (379.9, 22.3, 300.0) mm, 45% along the step")
    assert "inside keep-out box 'cable duct'" in there
    # translating at the trajectory's height instead passes below it
    plan_for(with_workcell(offset_home, keep_out=(box,), approach="descend-then-translate"), facts)


def test_a_fingertip_in_a_keep_out_box_is_refused(calibration, facts):
    # F1's tip descends from base z 200 to 100 at (400, 0): a fixture at 140-160 mm is in its way
    box = KeepOutBox("fixture", (390.0, -10.0, 140.0), (410.0, 10.0, 160.0))
    error = refused(with_workcell(calibration, keep_out=(box,)), facts)
    tips = [v for v in error.violations if "F1's fingertip centre" in v.detail]
    assert tips and tips[0].detail.startswith("approach: descend: F1's fingertip centre")


def test_the_table_clearance_is_refused_where_the_fingertips_come_too_low(calibration, facts):
    # the scene plane (the fingertips' height) is base z 100: a table at 98 leaves 2 mm < 4 mm
    error = refused(with_workcell(calibration, table_z_base_mm=98.0), facts)
    table = {(v.finger, v.detail.split(":")[0] + ":" + v.detail.split(":")[1]) for v in error.violations if v.limit == "table clearance"}
    assert ("F1", "approach: descend") in table  # F1 reaches the plane at the end of the descent
    assert ("F2", "approach: finger to start") in table  # F2 runs in the plane
    assert all("above the table (z 98.0 mm) < clearance 4.0 mm" in v.detail for v in error.violations)


def test_fingers_closer_than_the_minimum_separation_are_refused(calibration, facts):
    # small_paths ends with F1 at x 4 mm and F2 at x 25 mm: 21 mm apart
    error = refused(with_workcell(calibration, min_finger_separation_mm=22.0), facts)
    assert [(v.limit, v.segment_index) for v in error.violations] == [("finger separation", 1), ("finger separation", None)]
    assert error.violations[0].detail.startswith("segment 1: F1 and F2 fingertip centres 21.0 mm apart")
    assert error.violations[1].detail.startswith("release: open to home: F1 and F2 fingertip centres 21.0 mm apart")
    plan_for(with_workcell(calibration, min_finger_separation_mm=20.9), facts)


def test_fingertip_positions_follow_the_flange_and_the_counts(calibration, facts):
    plan = plan_for(calibration, facts)
    end = plan.segments[-1]
    f1, f2 = fingertips_base_mm(end.cobra.target, end.barrett.counts, calibration)
    assert f1 == pytest.approx([404.0, 0.0, 100.0])  # F1 at scene (0.004, 0): base (404, 0, 100)
    assert f2 == pytest.approx([425.0, 0.0, 100.0], abs=0.01)  # F2 at scene (0.025, 0)


# --- F1/F2 synchrony ----------------------------------------------------------------------------


def staged_paths(f2_end_x: float, f1_end_x: float = 0.015) -> FingertipPaths:
    """Segment 1: F1 to ``f1_end_x`` along x (10 mm by default) while F2 creeps from 30 mm to ``f2_end_x`` on its mechanism."""
    return small_paths(f1=[[0.0, 0.0], [0.005, 0.0], [f1_end_x, 0.0]], f2=[[0.03, 0.0], [0.03, 0.0], [f2_end_x, 0.0]])


def test_a_finger_slower_than_its_floor_moves_in_stages_that_keep_the_arms_time(calibration, facts):
    """F2 0.5 mm (165 counts) while F1 travels 10 mm in about 1 s: 0.8 counts/sample needed, 16 the
    least the hand takes. Sent as one move it would be done 20x early; in stages, each started on
    schedule, the finger is never more than one stage period (within the tolerance) ahead."""
    plan = plan_for(calibration, facts, staged_paths(0.0295))
    segment = plan.segments[1]
    move, arm_s = segment.barrett, segment.cobra.duration_s
    allowed = calibration.limits.sync_tolerance_for(arm_s)
    assert move.velocity == facts.barrett.velocity_min and move.duration_s == arm_s
    assert move.stages == math.ceil(arm_s / allowed) and move.stage_period_s <= allowed
    targets = move.stage_targets()
    assert len(targets) == move.stages and targets[-1] == move.counts
    steps = np.diff([move.start_counts, *targets])
    assert steps.max() - steps.min() <= 1  # equal stages, to the count
    one_move_s = abs(move.counts - move.start_counts) * facts.barrett.control_period_s / move.velocity
    assert arm_s / one_move_s > 15  # what a single move would have lost


def test_stages_too_short_for_their_serial_exchange_are_refused(calibration, facts):
    """F2 0.1 mm while F1 travels 5 mm in 0.52 s: ten stages 0.052 s apart, but each needs its move
    and position read over 9600 baud (about 0.055 s): the finger could not keep time; refused."""
    error = refused(calibration, facts, staged_paths(0.0299, f1_end_x=0.01))
    (sync,) = [v for v in error.violations if v.limit == SYNCHRONY]
    assert (sync.finger, sync.segment_index) == ("F2", 1)
    assert "stages" in sync.detail and "serial exchange" in sync.detail
    assert stage_exchange_s(facts.barrett) == pytest.approx(0.055, abs=0.002)


def test_the_straightened_resist_convex_runs_in_stages_and_per_interval_in_single_moves(resist_convex, facts):
    rig = load_calibration()
    straightened = compile_plan(Trajectory.from_paths(resist_convex, mode="straightened", speed_m_s=0.01), rig, facts)
    staged = [s for s in straightened.segments if s.barrett and s.barrett.stages > 1]
    assert staged and all(s.barrett.stage_period_s <= rig.limits.sync_tolerance_for(s.cobra.duration_s) for s in staged)
    plan = compile_plan(Trajectory.from_paths(resist_convex, mode="per_interval", speed_m_s=0.01), rig, facts)
    both = [s for s in plan.segments if s.cobra and s.barrett]
    assert both  # the last interval moves both
    for step in both:
        assert step.barrett.stages == 1
        assert abs(step.cobra.duration_s - step.barrett.duration_s) <= rig.limits.sync_tolerance_for(step.duration_s)


def test_a_matched_finger_takes_the_arms_time(calibration, facts):
    """Where the floor does not bind, the velocity is the one that takes the arm's duration, rounded."""
    plan = plan_for(calibration, facts, long_paths(), speed_m_s=0.02)
    (segment,) = plan.segments
    needed = abs(segment.barrett.counts - segment.barrett.start_counts) * facts.barrett.control_period_s / segment.cobra.duration_s
    assert segment.barrett.velocity == round(needed) > facts.barrett.velocity_min
    assert segment.barrett.duration_s == pytest.approx(segment.cobra.duration_s, rel=0.5 / needed)


# --- speed scale --------------------------------------------------------------------------------


def long_paths() -> FingertipPaths:
    """One interval: F1 20 mm along scene y, F2 15 mm along the mechanism (5000 counts)."""
    return small_paths(f1=[[0.0, 0.0], [0.0, 0.02]], f2=[[0.03, 0.0], [0.015, 0.0]])


def test_the_speed_scale_scales_every_speed_and_is_bound_by_the_hash(offset_home, facts):
    full = plan_for(offset_home, facts, long_paths(), speed_m_s=0.05)
    half = plan_for(offset_home, facts, long_paths(), speed_m_s=0.05, speed_scale=0.5)
    assert (full.speed_scale, half.speed_scale) == (1.0, 0.5) and half.sha256 != full.sha256
    assert plan_for(offset_home, facts, long_paths(), speed_m_s=0.05, speed_scale=0.5).sha256 == half.sha256
    assert names(half.steps) == names(full.steps)
    accel = 500.0
    for a, b in zip(full.steps, half.steps, strict=True):
        if a.cobra:
            assert b.cobra.speed_mm_s == pytest.approx(0.5 * a.cobra.speed_mm_s)
            # a trapezoid's cruise time is distance / speed: exactly twice as long
            cruise = [m.duration_s - m.speed_mm_s / accel for m in (a.cobra, b.cobra)]
            assert cruise[1] == pytest.approx(2.0 * cruise[0])
        if a.barrett and a.cobra is None:  # the finger alone: its velocity halved, within rounding
            assert abs(b.barrett.velocity - 0.5 * a.barrett.velocity) <= 0.5
            assert b.barrett.duration_s == pytest.approx(2.0 * a.barrett.duration_s, rel=0.5 / b.barrett.velocity + 1e-9)
    assert half.duration_s == pytest.approx(2.0 * full.duration_s, rel=0.05)


def test_at_ten_percent_a_finger_under_its_floor_moves_in_stages(offset_home, facts):
    full = plan_for(offset_home, facts, long_paths(), speed_m_s=0.02)
    tenth = plan_for(offset_home, facts, long_paths(), speed_m_s=0.02, speed_scale=0.1)
    (segment,) = tenth.segments
    assert full.segments[0].barrett.stages == 1 and segment.barrett.stages > 1
    assert segment.barrett.duration_s == segment.cobra.duration_s
    assert segment.barrett.stage_period_s <= offset_home.limits.sync_tolerance_for(segment.cobra.duration_s)


@pytest.mark.parametrize("scale", [0.0, -0.1, 1.01, math.nan, math.inf])
def test_a_speed_scale_outside_zero_to_one_is_refused(calibration, facts, scale):
    with pytest.raises(ValueError, match=r"speed_scale must be in \(0, 1\]"):
        plan_for(calibration, facts, speed_scale=scale)
    with pytest.raises(ValueError, match="speed_scale"):
        compile_retract(calibration.home.arm_pose(facts), 1000, calibration, facts, speed_scale=scale)


# --- retract after an abort ---------------------------------------------------------------------


def stopped_pose(x: float, y: float, z: float) -> CobraPose:
    return CobraPose(x, y, z, 0.0, 180.0, 0.0)


def test_the_retract_opens_the_finger_first_then_rises_translates_and_ends_at_home(offset_home, facts):
    stopped = stopped_pose(402.0, 0.0, 200.0)  # F1 pressed on the object, 2 mm into segment 1
    retract = compile_retract(stopped, 10300, offset_home, facts)
    assert names(retract.steps) == ["release: open to home", "return: rise", "return: translate"]
    release, up, across = retract.steps
    assert release.cobra is None and (release.barrett.start_counts, release.barrett.counts) == (10300, 300)
    assert up.barrett is None and across.barrett is None
    assert up.cobra.start == stopped and arm_direction(up) == "vertical" and up.cobra.target.z_mm == 300.0
    assert arm_direction(across) == "horizontal" and across.cobra.target == retract.home_pose
    assert retract.home_pose == offset_home.home.arm_pose(facts) and retract.duration_s == pytest.approx(
        sum(s.duration_s for s in retract.steps)
    )
    # its hash names where it starts and how fast it goes
    assert compile_retract(stopped, 10300, offset_home, facts).sha256 == retract.sha256
    others = {
        compile_retract(stopped, 10290, offset_home, facts).sha256,
        compile_retract(replace(stopped, x_mm=401.0), 10300, offset_home, facts).sha256,
        compile_retract(stopped, 10300, offset_home, facts, speed_scale=0.5).sha256,
    }
    assert retract.sha256 not in others and len(others) == 3


def test_a_retract_from_above_the_safe_height_translates_there_and_descends_home(offset_home, facts):
    retract = compile_retract(stopped_pose(420.0, 10.0, 330.0), offset_home.home.finger_counts, offset_home, facts)
    assert names(retract.steps) == ["return: translate", "return: descend"]  # the finger is home: no release
    assert retract.steps[0].cobra.target.z_mm == 330.0 and retract.steps[-1].cobra.target == retract.home_pose


def test_no_safe_retract_is_refused_with_the_reasons(offset_home, facts):
    # a box right above the stopped arm: the rise would enter it
    box = KeepOutBox("lamp", (395.0, -5.0, 250.0), (410.0, 5.0, 260.0))
    with pytest.raises(TrajectoryValidationError) as info:
        compile_retract(stopped_pose(402.0, 0.0, 200.0), 10300, with_workcell(offset_home, keep_out=(box,)), facts)
    assert [(v.limit, v.detail.split(":")[0] + ":" + v.detail.split(":")[1]) for v in info.value.violations] == [
        ("keep-out", "return: rise")
    ]
    with pytest.raises(TrajectoryValidationError) as info:
        compile_retract(stopped_pose(700.0, 0.0, 200.0), 10300, offset_home, facts)
    assert {v.limit for v in info.value.violations} >= {"reach"}
