"""Real-device tests: opt-in, run only with --robot-address HOST --hand-port PORT --rig FILE.

They move the real arm and finger a few millimetres: clear the workcell first. They run with the
real rig's own calibration file (purpose = "real"), never with the tests' bench rig.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import small_paths
from hardware.backends import real_devices
from hardware.calibration import load_calibration
from hardware.errors import ConfigurationError
from hardware.executor import Executor, ExecutorSettings
from hardware.plan import compile_plan
from hardware.recorder import Recorder
from hardware.trajectory import Trajectory

FIRST_RUN_SPEED_SCALE = 0.1


@pytest.fixture
def real_rig(pytestconfig):
    robot = pytestconfig.getoption("--robot-address", default=None)
    hand = pytestconfig.getoption("--hand-port", default=None)
    rig_file = pytestconfig.getoption("--rig", default=None)
    if not robot or not hand:
        pytest.skip("real-device test: pass --robot-address, --hand-port and --rig")
    if not rig_file:
        raise ConfigurationError('real-device tests need --rig: the real rig\'s calibration file (purpose = "real")')
    calibration = load_calibration(Path(rig_file))
    if calibration.purpose != "real":
        raise ConfigurationError(f'--rig {rig_file} is a {calibration.purpose} rig; the real devices need purpose = "real"')
    return robot, hand, calibration


def test_status_and_ping_on_the_real_cobra(real_rig, facts):
    robot, hand_port, calibration = real_rig
    with real_devices(calibration, facts, Recorder(), adept_host=robot, barrett_port=hand_port) as (arm, hand):
        arm.ping()
        status = arm.status()
        assert status.e_stopped == 0 and status.drives_powered == 1
        limits = hand.read_limits()
        assert limits.close_counts > limits.open_counts


def test_small_trajectory_on_the_real_rig_at_a_tenth_of_the_speed(real_rig, facts):
    """The hand must have been initialised (HI) since its power-up, e.g. from the console."""
    robot, hand_port, calibration = real_rig
    recorder = Recorder()
    plan = compile_plan(Trajectory.from_paths(small_paths(), speed_m_s=0.005), calibration, facts, speed_scale=FIRST_RUN_SPEED_SCALE)
    with real_devices(calibration, facts, recorder, adept_host=robot, barrett_port=hand_port) as (arm, hand):
        report = Executor(arm, hand, calibration, facts, recorder, ExecutorSettings()).run(plan)
    assert report.segments_completed == 2
