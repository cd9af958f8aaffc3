from __future__ import annotations

import hashlib
import json

import pytest

from conftest import small_result
from hardware.errors import TrajectoryFormatError
from hardware.trajectory import Trajectory


def test_per_interval_has_one_segment_per_pair_with_synchronised_speeds():
    traj = Trajectory.from_result(small_result(), mode="per_interval", speed_m_s=0.01)
    assert traj.segment_count == 2
    first_f1, first_f2 = traj.f1.segments[0], traj.f2.segments[0]
    assert first_f2.speed_m_s == pytest.approx(0.01)
    assert first_f1.speed_m_s == pytest.approx(0.01 * 2 / 3)
    assert first_f1.length_m / first_f1.speed_m_s == pytest.approx(first_f2.length_m / first_f2.speed_m_s)


def test_straightened_goes_start_to_end():
    traj = Trajectory.from_result(small_result(), mode="straightened", speed_m_s=0.01)
    assert traj.segment_count == 1
    assert traj.f1.segments[0].end_scene_m == (0.004, 0.0, 0.0)
    assert (traj.f2.segments[0].start_point, traj.f2.segments[0].end_point) == (0, 2)


def test_three_dimensional_points_are_accepted():
    result = small_result()
    result["trajectories"]["F1"] = [[0.0, 0.0, 0.001], [0.002, 0.0, 0.001], [0.004, 0.0, 0.002]]
    traj = Trajectory.from_result(result, speed_m_s=0.01)
    assert traj.f1.end_scene_m == (0.004, 0.0, 0.002)


def test_canonical_json_is_stable_and_hashable():
    a = Trajectory.from_result(small_result(), speed_m_s=0.01)
    b = Trajectory.from_result(json.loads(json.dumps(small_result())), speed_m_s=0.01)
    text = a.to_canonical_json()
    assert text == b.to_canonical_json()
    assert a.sha256() == hashlib.sha256(text.encode()).hexdigest()
    assert '"speed_m_s":"0.010000000"' in text and ", " not in text
    assert list(json.loads(text)) == sorted(json.loads(text))
    assert Trajectory.from_result(small_result(), speed_m_s=0.011).sha256() != a.sha256()


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda r: r.update(schema=2), "schema"),
        (lambda r: r["trajectories"].pop("F2"), "F2"),
        (lambda r: r["trajectories"]["F1"].append([0.0, 0.0]), "points"),
        (lambda r: r["trajectories"]["F1"].__setitem__(1, [float("nan"), 0.0]), "not finite"),
        (lambda r: r["frames"].pop(), "frames"),
    ],
)
def test_malformed_results_are_refused(mutate, message):
    result = small_result()
    mutate(result)
    with pytest.raises(TrajectoryFormatError, match=message):
        Trajectory.from_result(result, speed_m_s=0.01)


@pytest.mark.parametrize(("speed_m_s", "accel_m_s2"), [(1e-310, 0.5), (0.0, 0.5), (0.01, 5e-324), (float("inf"), 0.5)])
def test_speeds_and_accelerations_without_a_finite_duration_are_refused(speed_m_s, accel_m_s2):
    """A denormal speed made the shorter finger's proportional speed underflow to 0 (found by schemathesis)."""
    with pytest.raises(TrajectoryFormatError, match="at least"):
        Trajectory.from_result(small_result(), speed_m_s=speed_m_s, accel_m_s2=accel_m_s2)


def test_two_dimensional_hashes_are_unchanged_by_the_pickup_support():
    """Pinned from before 3D pickups could be derived (the 2D path and its canonical form are as they were)."""
    assert Trajectory.from_result(small_result(), speed_m_s=0.01).sha256() == \
        "891e97da5f9fbf078afca711fb4b291e43c5feea1a5ae031baa88efbf73828be"
    assert Trajectory.from_result(small_result(), mode="straightened", speed_m_s=0.01).sha256() == \
        "05ea5e8a58dcfa2432a056b49f37ed4de300aad9ee6cbf6fdffc9b383fcbe848"


def pickup_result(f1: list[list[float]], f2: list[list[float]], phases: list[str], rest_frames: int = 2) -> dict:
    """A minimal 3D pickup document: rest frames without fingertips, then one frame per point."""
    frames = [{"phase": "rest", "parameter": k / max(1, rest_frames - 1), "bodies": {"table": {"position": [0, 0, -0.05]}}}
              for k in range(rest_frames)]
    frames += [{"phase": phase, "parameter": float(k), "bodies": {"F1": {"position": a}, "F2": {"position": b}, "table": {}}}
               for k, (a, b, phase) in enumerate(zip(f1, f2, phases, strict=True))]
    return {"schema": 1, "analysis": "pickup", "frames": frames, "trajectories": {"F1": f1, "F2": f2}}


def squeeze_and_lift(events: int = 4, lift_events: int = 5) -> tuple[list[list[float]], list[list[float]], list[str]]:
    """F1 along +y, F2 along -y by 3 mm (events at uneven depths), a repeated frame, then both up by 20 mm."""
    depths = [0.0, 0.0002, 0.0011, 0.0019, 0.003][: events + 1]
    heights = [0.0, 1e-9, 2.5e-9, 0.0004, 0.011, 0.02][: lift_events + 1]
    f1 = [[0.0, -0.05 + d, 0.01] for d in depths] + [[0.0, -0.05 + depths[-1], 0.01 + h] for h in heights]
    f2 = [[0.0, 0.05 - d, 0.01] for d in depths] + [[0.0, 0.05 - depths[-1], 0.01 + h] for h in heights]
    return f1, f2, ["squeeze"] * len(depths) + ["lift"] * len(heights)


@pytest.mark.parametrize("mode", ["per_interval", "straightened"])
def test_a_pickup_is_its_squeeze_and_its_lift_with_frame_indices(mode):
    f1, f2, phases = squeeze_and_lift()
    traj = Trajectory.from_result(pickup_result(f1, f2, phases), mode=mode, speed_m_s=0.01)
    assert traj.segment_count == 2 and len(traj.parameters) == 2 + len(f1)
    squeeze, lift = traj.f1.segments
    assert (squeeze.start_point, squeeze.end_point, lift.start_point, lift.end_point) == (2, 6, 6, 2 + len(f1) - 1)
    assert squeeze.end_scene_m == pytest.approx((0.0, -0.047, 0.01)) and lift.end_scene_m == pytest.approx((0.0, -0.047, 0.03))
    assert traj.f2.segments[1].end_scene_m == pytest.approx((0.0, 0.047, 0.03))


def test_a_pickup_keeps_every_turn_reversal_and_change_of_pace():
    f1, f2, phases = squeeze_and_lift()
    kinked = [list(p) for p in f1]
    kinked[2][0] += 2e-9  # F1 leaves its line by 2 nm at the second squeeze event (frame 4)
    traj = Trajectory.from_result(pickup_result(kinked, f2, phases), speed_m_s=0.01)
    assert traj.segment_count > 2 and 4 in {s.end_point for s in traj.f1.segments}
    back1, back2 = [list(p) for p in f1], [list(p) for p in f2]
    for back in (back1, back2):
        back[7][2] = back[9][2] + 1e-4  # both up past a later frame's height, then down, then up: on one line
    assert Trajectory.from_result(pickup_result(back1, back2, phases), speed_m_s=0.01).segment_count > 2
    uneven = [list(p) for p in f2]
    uneven[3][1] -= 1e-4  # F2 ahead of F1's pace at one event: the fingers do not move together
    assert Trajectory.from_result(pickup_result(f1, uneven, phases), speed_m_s=0.01).segment_count > 2


def test_a_point_must_be_its_frame_position_and_both_fingers_must_appear_together():
    f1, f2, phases = squeeze_and_lift()
    shifted = pickup_result(f1, f2, phases)
    shifted["trajectories"]["F1"] = shifted["trajectories"]["F1"][1:] + shifted["trajectories"]["F1"][-1:]
    with pytest.raises(TrajectoryFormatError, match="F1 point 0 is not its position"):
        Trajectory.from_result(shifted, speed_m_s=0.01)
    lonely = pickup_result(f1, f2, phases)
    del lonely["frames"][3]["bodies"]["F2"]
    with pytest.raises(TrajectoryFormatError, match="frame 3 has F1 but not the other driven finger"):
        Trajectory.from_result(lonely, speed_m_s=0.01)
    short = pickup_result(f1, f2, phases)
    short["trajectories"]["F1"].pop()
    short["trajectories"]["F2"].pop()
    with pytest.raises(TrajectoryFormatError, match=r"11 frames for 10 trajectory points \(2 frames without F1 and F2\)"):
        Trajectory.from_result(short, speed_m_s=0.01)
