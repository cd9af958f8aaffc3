"""The bundled 3D pickup (examples/pickup_sphere.json) as a trajectory, a plan and an execution.

The pickup result has frames without fingertips (the rest phase, before the fingers are placed)
and hundreds of lift frames that are only the object's contact events: the trajectory must be
what the fingers do — the squeeze along d1, s·d2, then the lift — and the rig that executes it
must carry F2 up with F1 (rigs/pickup.toml: the hand rides on the Cobra).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from app.results import parse_result
from app.scenario import load_scenario
from app.solve import solve_scenario
from hardware.backends import simulated_devices
from hardware.calibration import RigCalibration, load_calibration, parse_calibration, rotation_zyz
from hardware.errors import ConfigurationError, TrajectoryValidationError
from hardware.executor import Executor, ExecutorSettings
from hardware.facts import DeviceFacts
from hardware.plan import compile_plan
from hardware.recorder import Recorder
from hardware.trajectory import FingertipPaths, Trajectory

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "pickup_sphere.json"
PICKUP_RIG = ROOT / "hardware" / "rigs" / "pickup.toml"
TIME_SCALE = 50.0


@pytest.fixture(scope="module")
def pickup() -> dict:
    """The result document of examples/pickup_sphere.json as `softgrasp solve` writes it and the
    console stores it (JSON text); the solve takes a few seconds."""
    return json.loads(json.dumps(solve_scenario(load_scenario(EXAMPLE)), allow_nan=False))


@pytest.fixture(scope="module")
def paths(pickup) -> FingertipPaths:
    """The fingertip paths of that document, read back through the result model."""
    return parse_result(pickup).fingertip_paths()


@pytest.fixture(scope="module")
def pickup_rig() -> RigCalibration:
    return load_calibration(PICKUP_RIG)


def finger_frames(result: dict) -> list[int]:
    return [i for i, frame in enumerate(result["frames"]) if "F1" in frame["bodies"]]


def test_the_rest_frames_have_no_fingertips_and_the_points_follow_the_other_frames(pickup, paths):
    """The 422 '295 frames for 290 trajectory points': the points are per frame a finger is in."""
    frames = pickup["frames"]
    with_fingers = finger_frames(pickup)
    assert {frames[i]["phase"] for i in range(len(frames)) if i not in with_fingers} == {"rest"}
    assert len(frames) - len(with_fingers) == sum(f["phase"] == "rest" for f in frames) > 0
    assert len(pickup["trajectories"]["F1"]) == len(with_fingers) < len(frames)
    traj = Trajectory.from_paths(paths, speed_m_s=0.01)
    assert len(traj.parameters) == len(frames)
    assert traj.f1.start_scene_m == tuple(frames[with_fingers[0]]["bodies"]["F1"]["position"])


@pytest.mark.parametrize("mode", ["per_interval", "straightened"])
def test_the_trajectory_is_the_squeeze_then_the_lift_in_the_scene_frame(pickup, paths, mode):
    scenario = json.loads(EXAMPLE.read_text())["pickup"]
    d1, d2 = (np.asarray(scenario[k]) / np.linalg.norm(scenario[k]) for k in ("d1", "d2"))
    frames = pickup["frames"]
    squeeze = [i for i, f in enumerate(frames) if f["phase"] == "squeeze"]
    traj = Trajectory.from_paths(paths, mode=mode, speed_m_s=0.01)
    assert traj.segment_count == 2
    (s1, l1), (s2, l2) = traj.f1.segments, traj.f2.segments
    # the squeeze: from the fingers' placement to the depth at which the lift test passed
    assert (s1.start_point, s1.end_point) == (squeeze[0], squeeze[-1])
    depth = pickup["lift_depth"]
    assert np.subtract(s1.end_scene_m, s1.start_scene_m) == pytest.approx(depth * d1, abs=1e-12)
    assert np.subtract(s2.end_scene_m, s2.start_scene_m) == pytest.approx(depth * scenario["s"] * d2, abs=1e-12)
    assert s1.speed_m_s == pytest.approx(0.01) and s2.speed_m_s == pytest.approx(0.01)  # s = 1: same travel
    # the lift (and the carry after the release): both straight up by the lift height, to the last frame
    assert (l1.start_point, l1.end_point) == (squeeze[-1], len(frames) - 1)
    for lift, name in ((l1, "F1"), (l2, "F2")):
        assert np.subtract(lift.end_scene_m, lift.start_scene_m) == pytest.approx([0, 0, scenario["lift_height"]], abs=1e-12)
        assert lift.end_scene_m == tuple(frames[-1]["bodies"][name]["position"])


def test_every_frame_lies_on_the_trajectory_at_one_instant_for_both_fingers(pickup, paths):
    """Joining the intervals loses nothing: each frame's F1 and F2 are on their segments at one common
    fraction of the segment (so at the same moment), within a nanometre."""
    traj = Trajectory.from_paths(paths, speed_m_s=0.01)
    frames = pickup["frames"]
    checked = 0
    for k, (a, b) in enumerate(zip(traj.f1.segments, traj.f2.segments, strict=True)):
        for index in range(a.start_point, a.end_point + 1):
            p1 = np.asarray(frames[index]["bodies"]["F1"]["position"])
            p2 = np.asarray(frames[index]["bodies"]["F2"]["position"])
            d1 = np.subtract(a.end_scene_m, a.start_scene_m)
            fraction = float((p1 - a.start_scene_m) @ d1 / (d1 @ d1))
            assert -1e-9 <= fraction <= 1 + 1e-9, (k, index)
            assert np.linalg.norm(p1 - (a.start_scene_m + fraction * d1)) < 1e-9
            assert np.linalg.norm(p2 - (b.start_scene_m + fraction * np.subtract(b.end_scene_m, b.start_scene_m))) < 1e-9
            checked += 1
    assert checked == len(finger_frames(pickup)) + 1  # the squeeze's last frame ends one and starts the other


def test_the_thesis_4_4_rig_cannot_lift_f2(paths, facts):
    """rigs/simulated.toml fixes the mechanism beside the object: F2's lift is 20 mm off its axis."""
    with pytest.raises(TrajectoryValidationError) as error:
        compile_plan(Trajectory.from_paths(paths, speed_m_s=0.01), load_calibration(), facts)
    lift = [v for v in error.value.violations if v.segment_index == 1 and v.limit == "F2 along mechanism axis"]
    assert lift and "20.000 mm" in lift[0].detail


def test_on_the_pickup_rig_the_squeeze_moves_both_and_the_lift_is_the_arm_alone(pickup, paths, pickup_rig, facts):
    scenario = json.loads(EXAMPLE.read_text())["pickup"]
    d1, d2 = (np.asarray(scenario[k]) / np.linalg.norm(scenario[k]) for k in ("d1", "d2"))
    traj = Trajectory.from_paths(paths, speed_m_s=0.01)
    plan = compile_plan(traj, pickup_rig, facts)
    squeeze, lift = plan.segments
    # the squeeze: the arm moves F1 along d1, the mechanism moves F2 relative to F1 by depth·(s·d2 − d1)
    barrett = pickup_rig.barrett
    start_mm = barrett.mechanism_mm(traj.f2.start_scene_m, traj.f1.start_scene_m)
    squeezed_mm = barrett.mechanism_mm(traj.f2.segments[0].end_scene_m, traj.f1.segments[0].end_scene_m)
    assert squeezed_mm - start_mm == pytest.approx(1000 * pickup["lift_depth"] * np.linalg.norm(scenario["s"] * d2 - d1))
    assert plan.start_counts == round(barrett.counts_from_mm(start_mm))
    assert squeeze.cobra is not None and squeeze.barrett is not None
    assert squeeze.barrett.counts == round(barrett.counts_from_mm(squeezed_mm)) > plan.start_counts
    # the lift: a Cobra Z move by the lift height; the finger holds its counts
    assert lift.barrett is None and lift.cobra is not None
    start, end = np.asarray(squeeze.cobra.target.as_tuple()[:3]), np.asarray(lift.cobra.target.as_tuple()[:3])
    assert end - start == pytest.approx([0.0, 0.0, 1000 * scenario["lift_height"]], abs=1e-9)


def fingertips(pose, counts: int, calibration: RigCalibration, facts: DeviceFacts) -> tuple[np.ndarray, np.ndarray]:
    """F1's and F2's tip centres (scene, m) for a flange pose and the finger's counts."""
    cobra = calibration.cobra
    R_base_flange = rotation_zyz(pose.yaw_deg, pose.pitch_deg, pose.roll_deg)
    tip_base = np.asarray(pose.as_tuple()[:3]) / 1000.0 + R_base_flange @ np.asarray(cobra.fingertip_flange_m)
    f1 = (np.linalg.inv(cobra.T_base_scene) @ np.array([*tip_base, 1.0]))[:3]
    mm = calibration.barrett.mm_from_counts(counts)
    f2 = calibration.barrett.origin_at(f1) + mm / 1000.0 * np.asarray(calibration.barrett.axis_scene)
    return f1, f2


def test_the_pickup_plan_keeps_the_fingertips_above_the_table_and_apart(paths, pickup_rig, facts):
    """At the end of every step (the tips' positions computed here from the flange and the counts):
    both tips clear the rested sphere's table by the tip radius and margin and never meet."""
    traj = Trajectory.from_paths(paths, speed_m_s=0.01)
    plan = compile_plan(traj, pickup_rig, facts)
    workcell = pickup_rig.workcell
    pose, counts, lowest_mm = plan.home_pose, plan.home_counts, math.inf
    for step in plan.steps:
        pose = step.cobra.target if step.cobra else pose
        counts = step.barrett.counts if step.barrett else counts
        f1, f2 = (
            (pickup_rig.cobra.T_base_scene @ np.array([*tip, 1.0]))[:3] * 1000.0 for tip in fingertips(pose, counts, pickup_rig, facts)
        )
        lowest_mm = min(lowest_mm, f1[2], f2[2])
        assert np.linalg.norm(f1 - f2) >= workcell.min_finger_separation_mm, step.name
    assert lowest_mm >= workcell.table_z_base_mm + workcell.fingertip_clearance_mm
    # the lowest is a trajectory point (scene origin at base z 100 mm), within a count of the mechanism
    lowest_point_m = min(p[2] for path in (traj.f1, traj.f2) for p in (path.start_scene_m, *(s.end_scene_m for s in path.segments)))
    assert lowest_mm == pytest.approx(100.0 + 1000.0 * lowest_point_m, abs=0.01)


def test_the_simulated_pickup_rig_executes_it_and_the_fingers_end_where_the_trajectory_does(paths, pickup_rig, facts):
    traj = Trajectory.from_paths(paths, speed_m_s=0.01)
    recorder = Recorder()
    progress = []
    with simulated_devices(pickup_rig, facts, recorder, time_scale=TIME_SCALE) as (arm, finger):
        report = Executor(
            arm, finger, pickup_rig, facts, recorder, ExecutorSettings(time_scale=TIME_SCALE), on_progress=progress.append
        ).run(traj)
    assert report.segments_completed == traj.segment_count == 2
    after = {p.segment_index: p for p in progress if p.segment_index is not None}
    count_mm = 1.0 / max(np.diff(pickup_rig.barrett.table_counts) / np.diff(pickup_rig.barrett.table_mm))  # one count
    for index in range(traj.segment_count):
        f1, f2 = fingertips(after[index].flange_pose, after[index].finger_counts, pickup_rig, facts)
        assert np.linalg.norm(f1 - traj.f1.segments[index].end_scene_m) < 1e-6, index
        assert np.linalg.norm(f2 - traj.f2.segments[index].end_scene_m) < count_mm / 1000.0, index
    sent = [r.data for r in recorder.records(device="barrett", direction="tx")]
    moves = [data for data in sent if data.startswith(b"2M ")]
    squeezed = f"2M {after[0].finger_counts}\r".encode()
    assert squeezed in moves and moves.count(squeezed) == 1  # one squeeze; the lift sends the finger nothing


def test_the_mechanism_mount_is_parsed_and_defaults_to_the_scene():
    text = PICKUP_RIG.read_text()
    data = tomllib.loads(text)
    assert load_calibration().barrett.mount == "scene" and not load_calibration().barrett.carried_by_arm
    carried = parse_calibration(data, "pickup").barrett
    assert carried.carried_by_arm and carried.origin_at([0.01, 0.0, 0.0]) == pytest.approx(
        np.add(data["barrett"]["origin_from_f1_m"], [0.01, 0.0, 0.0])
    )
    for change, message in (
        (lambda b: b.update(mount="table"), "mount must be"),
        (lambda b: b.update(origin_scene_m=[0.0, 0.0, 0.0]), "not origin_scene_m"),
        (lambda b: b.pop("origin_from_f1_m"), "origin_from_f1_m"),
    ):
        broken = tomllib.loads(text)
        change(broken["barrett"])
        with pytest.raises(ConfigurationError, match=message):
            parse_calibration(broken, "broken")
    fixed = tomllib.loads((ROOT / "hardware" / "rigs" / "simulated.toml").read_text())
    fixed["barrett"]["origin_from_f1_m"] = [0.0, 0.0, 0.0]
    with pytest.raises(ConfigurationError, match="is for mount = 'arm'"):
        parse_calibration(fixed, "broken")
