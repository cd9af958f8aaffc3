from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from conftest import SMALL_F1, SMALL_F2, small_paths
from hardware.errors import TrajectoryFormatError
from hardware.trajectory import FingertipPaths, Trajectory


def test_per_interval_has_one_segment_per_pair_with_synchronised_speeds():
    traj = Trajectory.from_paths(small_paths(), mode="per_interval", speed_m_s=0.01)
    assert traj.segment_count == 2
    first_f1, first_f2 = traj.f1.segments[0], traj.f2.segments[0]
    assert first_f2.speed_m_s == pytest.approx(0.01)
    assert first_f1.speed_m_s == pytest.approx(0.01 * 2 / 3)
    assert first_f1.length_m / first_f1.speed_m_s == pytest.approx(first_f2.length_m / first_f2.speed_m_s)


def test_the_longer_finger_moves_at_exactly_the_requested_speed():
    """(speed × L) / L is not always speed in floating point (0.05 × 1.0245438102774347e-4 / the same is
    0.05000000000000001): a trajectory at the rig's speed cap must not exceed it by round-off."""
    length = 1.0245438102774347e-4
    assert 0.05 * length / length != 0.05
    paths = small_paths(f1=[[0.0, 0.0], [length, 0.0], [2 * length, 0.0]], f2=[[0.0, 0.01], [0.5 * length, 0.01], [length, 0.01]])
    traj = Trajectory.from_paths(paths, mode="per_interval", speed_m_s=0.05)
    assert [segment.speed_m_s for segment in traj.f1.segments] == [0.05, 0.05]
    assert all(segment.speed_m_s < 0.05 for segment in traj.f2.segments)


def test_straightened_goes_start_to_end():
    traj = Trajectory.from_paths(small_paths(), mode="straightened", speed_m_s=0.01)
    assert traj.segment_count == 1
    assert traj.f1.segments[0].end_scene_m == (0.004, 0.0, 0.0)
    assert (traj.f2.segments[0].start_point, traj.f2.segments[0].end_point) == (0, 2)


def test_three_dimensional_points_are_accepted():
    traj = Trajectory.from_paths(small_paths(f1=[[0.0, 0.0, 0.001], [0.002, 0.0, 0.001], [0.004, 0.0, 0.002]]), speed_m_s=0.01)
    assert traj.f1.end_scene_m == (0.004, 0.0, 0.002)


def test_canonical_json_is_stable_and_hashable():
    a = Trajectory.from_paths(small_paths(), speed_m_s=0.01)
    b = Trajectory.from_paths(small_paths(f1=json.loads(json.dumps(SMALL_F1))), speed_m_s=0.01)
    text = a.to_canonical_json()
    assert text == b.to_canonical_json()
    assert a.sha256() == hashlib.sha256(text.encode()).hexdigest()
    assert '"speed_m_s":"0.010000000"' in text and ", " not in text
    assert list(json.loads(text)) == sorted(json.loads(text))
    assert Trajectory.from_paths(small_paths(), speed_m_s=0.011).sha256() != a.sha256()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(f2_m=np.zeros((0, 2))), "F2 points have shape"),
        (dict(f1_m=np.array([*SMALL_F1, (0.0, 0.0)])), "F1 has 4 points, F2 has 3"),
        (dict(f1_m=np.array([SMALL_F1[0], (float("nan"), 0.0), SMALL_F1[2]])), "F1 point 1 is not finite"),
        (dict(frames=(0, 1)), "2 frames and 3 phases for 3 trajectory points"),
        (dict(frames=(0, 2, 1)), "not increasing indices"),
        (dict(parameters=(0.0, 1.0)), "not increasing indices into the 2 frames"),
    ],
)
def test_malformed_paths_are_refused(change, message):
    fields = dict(
        f1_m=np.array(SMALL_F1),
        f2_m=np.array(SMALL_F2),
        frames=(0, 1, 2),
        phases=("squeeze",) * 3,
        parameters=(0.0, 0.5, 1.0),
        motion="planar",
    )
    with pytest.raises(TrajectoryFormatError, match=message):
        FingertipPaths(**{**fields, **change})


def test_paths_from_frames_take_the_frames_with_both_driven_fingers():
    frames = [
        ("rest", 0.0, {"table": (0.0, 0.0, 0.0)}),
        ("squeeze", 0.0, {"F1": (0.0, 0.0, 0.0), "F2": (0.1, 0.0, 0.0), "table": (0.0, 0.0, 0.0)}),
        ("squeeze", 0.5, {"F1": (0.01, 0.0, 0.0), "F2": (0.09, 0.0, 0.0)}),
    ]
    paths = FingertipPaths.from_frames(frames, "pickup")
    assert paths.frames == (1, 2) and paths.phases == ("squeeze", "squeeze") and paths.parameters == (0.0, 0.0, 0.5)
    assert paths.f2_m.tolist() == [[0.1, 0.0, 0.0], [0.09, 0.0, 0.0]]
    lonely = [*frames[:2], ("squeeze", 0.5, {"F1": (0.01, 0.0, 0.0)})]
    with pytest.raises(TrajectoryFormatError, match="frame 2 has F1 but not the other driven finger"):
        FingertipPaths.from_frames(lonely, "pickup")
    with pytest.raises(TrajectoryFormatError, match="none of the 1 frames has both F1 and F2"):
        FingertipPaths.from_frames(frames[:1], "pickup")


@pytest.mark.parametrize(("speed_m_s", "accel_m_s2"), [(1e-310, 0.5), (0.0, 0.5), (0.01, 5e-324), (float("inf"), 0.5)])
def test_speeds_and_accelerations_without_a_finite_duration_are_refused(speed_m_s, accel_m_s2):
    """A denormal speed made the shorter finger's proportional speed underflow to 0 (found by schemathesis)."""
    with pytest.raises(TrajectoryFormatError, match="at least"):
        Trajectory.from_paths(small_paths(), speed_m_s=speed_m_s, accel_m_s2=accel_m_s2)


def test_two_dimensional_hashes_are_unchanged_by_the_pickup_support():
    """Pinned from before 3D pickups could be derived (the 2D path and its canonical form are as they were)."""
    assert (
        Trajectory.from_paths(small_paths(), speed_m_s=0.01).sha256() == "891e97da5f9fbf078afca711fb4b291e43c5feea1a5ae031baa88efbf73828be"
    )
    assert (
        Trajectory.from_paths(small_paths(), mode="straightened", speed_m_s=0.01).sha256()
        == "05ea5e8a58dcfa2432a056b49f37ed4de300aad9ee6cbf6fdffc9b383fcbe848"
    )


def pickup_paths(f1: list[list[float]], f2: list[list[float]], phases: list[str], rest_frames: int = 2) -> FingertipPaths:
    """A pickup's paths: `rest_frames` frames without fingertips, then one frame per point."""
    return FingertipPaths(
        f1_m=np.array(f1),
        f2_m=np.array(f2),
        frames=tuple(range(rest_frames, rest_frames + len(f1))),
        phases=tuple(phases),
        parameters=tuple(k / max(1, rest_frames - 1) for k in range(rest_frames)) + tuple(float(k) for k in range(len(f1))),
        motion="pickup",
    )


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
    traj = Trajectory.from_paths(pickup_paths(f1, f2, phases), mode=mode, speed_m_s=0.01)
    assert traj.segment_count == 2 and len(traj.parameters) == 2 + len(f1)
    squeeze, lift = traj.f1.segments
    assert (squeeze.start_point, squeeze.end_point, lift.start_point, lift.end_point) == (2, 6, 6, 2 + len(f1) - 1)
    assert squeeze.end_scene_m == pytest.approx((0.0, -0.047, 0.01)) and lift.end_scene_m == pytest.approx((0.0, -0.047, 0.03))
    assert traj.f2.segments[1].end_scene_m == pytest.approx((0.0, 0.047, 0.03))


def test_a_pickup_keeps_every_turn_reversal_and_change_of_pace():
    f1, f2, phases = squeeze_and_lift()
    kinked = [list(p) for p in f1]
    kinked[2][0] += 2e-9  # F1 leaves its line by 2 nm at the second squeeze event (frame 4)
    traj = Trajectory.from_paths(pickup_paths(kinked, f2, phases), speed_m_s=0.01)
    assert traj.segment_count > 2 and 4 in {s.end_point for s in traj.f1.segments}
    back1, back2 = [list(p) for p in f1], [list(p) for p in f2]
    for back in (back1, back2):
        back[7][2] = back[9][2] + 1e-4  # both up past a later frame's height, then down, then up: on one line
    assert Trajectory.from_paths(pickup_paths(back1, back2, phases), speed_m_s=0.01).segment_count > 2
    uneven = [list(p) for p in f2]
    uneven[3][1] -= 1e-4  # F2 ahead of F1's pace at one event: the fingers do not move together
    assert Trajectory.from_paths(pickup_paths(f1, uneven, phases), speed_m_s=0.01).segment_count > 2
