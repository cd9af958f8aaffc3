"""Validation refuses each limit violation, naming point and limit, before any byte is sent."""

from __future__ import annotations

from dataclasses import replace

import pytest

from conftest import SMALL_F1, SMALL_F2, small_paths
from hardware.adept.driver import AdeptCobra
from hardware.barrett.driver import BarrettHand
from hardware.errors import ExecutionAborted, TrajectoryValidationError
from hardware.executor import Executor
from hardware.expected_protocol import expected_protocol
from hardware.plan import compile_plan
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory


def violations(calibration, facts, paths, speed_m_s=0.01, accel_m_s2=0.5):
    traj = Trajectory.from_paths(paths, speed_m_s=speed_m_s, accel_m_s2=accel_m_s2)
    with pytest.raises(TrajectoryValidationError) as info:
        compile_plan(traj, calibration, facts)
    return info.value


def with_point(finger, index, point):
    """`small_paths()` with `finger`'s point `index` moved to `point` (all its points in 3D if that one is)."""
    path = [[*p, 0.0][: len(point)] for p in {"F1": SMALL_F1, "F2": SMALL_F2}[finger]]
    path[index] = point
    return small_paths(**{finger.lower(): path})


@pytest.mark.parametrize(
    ("finger", "index", "point", "limit"),
    [
        ("F1", 2, [0.21, 0.0], "reach"),
        ("F1", 2, [-0.25, 0.0], "inner radius"),
        ("F1", 1, [0.0, 0.0, 0.2], "Z stroke"),
        ("F1", 1, [-0.4, -0.4], "joint 1"),
        ("F2", 2, [0.0595, 0.0], "Barrett range [OT, CT] minus margin"),
        ("F2", 1, [0.027, 0.002], "F2 along mechanism axis"),
    ],
)
def test_each_limit_is_named_with_its_point(calibration, facts, finger, index, point, limit):
    error = violations(calibration, facts, with_point(finger, index, point))
    assert any(v.finger == finger and v.point_index == index and v.limit == limit for v in error.violations), str(error)
    assert f"{finger} point {index}" in str(error) and limit in str(error)


def test_too_fast_is_refused(calibration, facts):
    error = violations(calibration, facts, small_paths(), speed_m_s=0.08)
    assert [v.limit for v in error.violations if v.limit == "speed cap"]
    assert "0.0800 m/s > 0.0500 m/s" in str(error)


def test_too_strong_acceleration_is_refused(calibration, facts):
    error = violations(calibration, facts, small_paths(), accel_m_s2=0.9)
    assert any(v.limit == "acceleration cap" for v in error.violations)


def test_disabled_strain_limit_is_refused(calibration, facts):
    disabled = replace(calibration, limits=replace(calibration.limits, hsg=255))
    error = violations(disabled, facts, small_paths())
    assert [v.limit for v in error.violations] == ["strain limit (HSG)"]


def test_barrett_velocity_above_range_is_refused(calibration, facts):
    """F2 alone (the arm still) planned at 5 m/s: 990 counts in 0.6 ms need 8250 counts/sample."""
    fast = replace(calibration, limits=replace(calibration.limits, max_speed_m_s=10.0))
    error = violations(fast, facts, small_paths(f1=[[0.0, 0.0]] * 3), speed_m_s=5.0)
    assert any(v.limit == "Barrett velocity" and v.segment_index == 0 and "8250 counts/sample" in v.detail for v in error.violations), str(
        error
    )


def test_valid_trajectory_compiles(calibration, facts):
    plan = compile_plan(Trajectory.from_paths(small_paths(), speed_m_s=0.01), calibration, facts)
    assert [s.barrett.counts for s in plan.segments] == [10290, 10950]
    assert plan.segments[1].cobra.target.x_mm == pytest.approx(404.0)


def test_refused_trajectory_sends_no_byte(calibration, facts):
    recorder = Recorder()
    with (
        expected_protocol([], "adept.motion", recorder) as motion,
        expected_protocol([], "adept.system", recorder) as system,
        expected_protocol([], "barrett", recorder) as serial,
    ):
        executor = Executor(
            AdeptCobra(motion, system, facts.adept, heartbeat=False),
            BarrettHand(serial, facts.barrett, motor="2"),
            calibration,
            facts,
            recorder,
        )
        with pytest.raises(TrajectoryValidationError):
            executor.run(Trajectory.from_paths(with_point("F1", 2, [0.21, 0.0]), speed_m_s=0.01))
    assert recorder.records(direction="tx") == ()
    assert not issubclass(TrajectoryValidationError, ExecutionAborted)
