from __future__ import annotations

from collections.abc import Iterator

from pathlib import Path

import pytest

from hardware.adept.emulator import AdeptEmulator
from hardware.adept.simple_message import CobraPose
from hardware.barrett.emulator import BarrettEmulator
from hardware.calibration import RigCalibration, load_calibration
from hardware.facts import DeviceFacts, load_facts

TIME_SCALE = 20.0


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--robot-address", default=None, help="host of the Cobra's V+ server: enables real-device tests")
    parser.addoption("--hand-port", default=None, help="serial port of the Barrett Hand: enables real-device tests")
    parser.addoption("--rig", default=None, help="the real rig's calibration file (purpose = \"real\"): required by real-device tests")


@pytest.fixture(scope="session")
def facts() -> DeviceFacts:
    return load_facts()


TEST_RIG = Path(__file__).parent / "data" / "bench_rig.toml"


@pytest.fixture(scope="session")
def calibration() -> RigCalibration:
    """The tests' own rig, so that the packaged simulated rig can follow the bundled example."""
    return load_calibration(TEST_RIG)


def small_result() -> dict:
    """Two intervals: F1 advances 4 mm along scene x, F2 advances 5 mm toward it along its axis."""
    return {
        "schema": 1,
        "dimension": 2,
        "trajectories": {
            "F1": [[0.0, 0.0], [0.002, 0.0], [0.004, 0.0]],
            "F2": [[0.03, 0.0], [0.027, 0.0], [0.025, 0.0]],
            "A": [[0.015, 0.0], [0.015, 0.0], [0.015, 0.0]],
        },
        "frames": [{"parameter": 0.0}, {"parameter": 0.5}, {"parameter": 1.0}],
    }


@pytest.fixture
def adept_emulator(facts: DeviceFacts) -> Iterator[AdeptEmulator]:
    home = CobraPose(400.0, 0.0, 300.0, 0.0, 180.0, 0.0)  # the test rig's home (bench_rig.toml)
    with AdeptEmulator(facts.adept, facts.cobra, time_scale=TIME_SCALE, home=home) as emulator:
        yield emulator


@pytest.fixture
def barrett_emulator(facts: DeviceFacts) -> Iterator[BarrettEmulator]:
    with BarrettEmulator(facts.barrett, time_scale=TIME_SCALE) as emulator:
        yield emulator
