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
