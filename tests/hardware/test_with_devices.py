"""Real-device tests: opt-in, run only with --robot-address HOST --hand-port PORT.

They move the real arm and finger a few millimetres: clear the workcell first.
"""

from __future__ import annotations

import pytest

from conftest import small_result
from hardware.backends import real_devices
from hardware.executor import Executor
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory


@pytest.fixture
def addresses(pytestconfig):
    robot = pytestconfig.getoption("--robot-address", default=None)
    hand = pytestconfig.getoption("--hand-port", default=None)
    if not robot or not hand:
        pytest.skip("real-device test: pass --robot-address and --hand-port")
    return robot, hand


def test_status_and_ping_on_the_real_cobra(addresses, calibration, facts):
    robot, hand_port = addresses
    with real_devices(calibration, facts, Recorder(), adept_host=robot, barrett_port=hand_port) as (arm, hand):
        arm.ping()
        status = arm.status()
        assert status.e_stopped == 0 and status.drives_powered == 1
        limits = hand.read_limits()
        assert limits.close_counts > limits.open_counts


def test_small_trajectory_on_the_real_rig(addresses, calibration, facts):
    robot, hand_port = addresses
    recorder = Recorder()
    with real_devices(calibration, facts, recorder, adept_host=robot, barrett_port=hand_port) as (arm, hand):
        report = Executor(arm, hand, calibration, facts, recorder).run(Trajectory.from_result(small_result(), speed_m_s=0.005))
    assert report.segments_completed == 2
