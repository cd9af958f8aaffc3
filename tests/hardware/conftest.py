from __future__ import annotations

from collections.abc import Iterator

from pathlib import Path

import numpy as np
import pytest

from app.results import EventCounts, FrictionalFrame, FrictionalPhase, FrictionalResult, PlacedFinger, PlanarBody, PlanarMesh
from app.scenario import Material
from hardware.adept.emulator import AdeptEmulator
from hardware.adept.simple_message import CobraPose
from hardware.barrett.emulator import BarrettEmulator
from hardware.calibration import RigCalibration, load_calibration
from hardware.facts import DeviceFacts, load_facts
from hardware.trajectory import FingertipPaths

TIME_SCALE = 20.0


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--robot-address", default=None, help="host of the Cobra's V+ server: enables real-device tests")
    parser.addoption("--hand-port", default=None, help="serial port of the Barrett Hand: enables real-device tests")
    parser.addoption("--rig", default=None, help='the real rig\'s calibration file (purpose = "real"): required by real-device tests')


@pytest.fixture(scope="session")
def facts() -> DeviceFacts:
    return load_facts()


TEST_RIG = Path(__file__).parent / "data" / "bench_rig.toml"


@pytest.fixture(scope="session")
def calibration() -> RigCalibration:
    """The tests' own rig, so that the packaged simulated rig can follow the bundled example."""
    return load_calibration(TEST_RIG)


SMALL_F1 = ((0.0, 0.0), (0.002, 0.0), (0.004, 0.0))
SMALL_F2 = ((0.03, 0.0), (0.027, 0.0), (0.025, 0.0))


def small_paths(f1=SMALL_F1, f2=SMALL_F2) -> FingertipPaths:
    """F1's and F2's tip centres (m) at frames 0, 1, ... with parameters evenly from 0 to 1; by default two
    intervals: F1 advances 4 mm along scene x, F2 advances 5 mm toward it along its axis."""
    count = len(f1)
    return FingertipPaths(
        f1_m=np.array(f1, dtype=float),
        f2_m=np.array(f2, dtype=float),
        frames=tuple(range(count)),
        phases=("squeeze",) * count,
        parameters=tuple(k / (count - 1) for k in range(count)),
        motion="planar",
    )


def small_result() -> dict:
    """A frictional result document, as `softgrasp solve` writes it, whose fingertip paths are `small_paths()`:
    a one-triangle sheet, one frame per point, no contacts and no events."""
    nodes = [(0.0, 0.05), (0.01, 0.05), (0.0, 0.06)]
    frames = [
        FrictionalFrame(
            phase="squeeze",
            parameter=k / (len(SMALL_F1) - 1),
            events=[],
            displacements=[(0.0, 0.0)] * len(nodes),
            bodies={
                "F1": PlanarBody(position=a, contacts=[], force=(0.0, 0.0)),
                "F2": PlanarBody(position=b, contacts=[], force=(0.0, 0.0)),
            },
            work={"F1": 0.0, "F2": 0.0},
        )
        for k, (a, b) in enumerate(zip(SMALL_F1, SMALL_F2))
    ]
    counts = EventCounts(A=0, B=0, C=0, D=0)
    work = {"F1": 0.0, "F2": 0.0}
    translations = {name: tuple(np.subtract(path[-1], path[0])) for name, path in (("F1", SMALL_F1), ("F2", SMALL_F2))}
    return FrictionalResult(
        analysis="frictional",
        name="small",
        status="completed",
        reason="squeeze completed",
        mesh=PlanarMesh(nodes=nodes, triangles=[(0, 1, 2)], boundary=[0, 1, 2]),
        material=Material(E=2.0e5, nu=0.3, thickness=0.01),
        fingers={name: PlacedFinger(node=k, tip_radius=0.02, mu=0.4) for k, name in enumerate(("F1", "F2"))},
        events=[],
        frames=frames,
        trajectories={"F1": list(SMALL_F1), "F2": list(SMALL_F2)},
        phases={
            "squeeze": FrictionalPhase(
                parameter_range=(0.0, 1.0), counts=counts, work=work, translations=translations, force_along_translation={}
            )
        },
        work=work,
        counts=counts,
        force_along_translation={},
    ).model_dump(mode="json")


@pytest.fixture
def adept_emulator(facts: DeviceFacts) -> Iterator[AdeptEmulator]:
    home = CobraPose(400.0, 0.0, 300.0, 0.0, 180.0, 0.0)  # the test rig's home (bench_rig.toml)
    with AdeptEmulator(facts.adept, facts.cobra, time_scale=TIME_SCALE, home=home) as emulator:
        yield emulator


@pytest.fixture
def barrett_emulator(facts: DeviceFacts) -> Iterator[BarrettEmulator]:
    with BarrettEmulator(facts.barrett, time_scale=TIME_SCALE) as emulator:
        yield emulator
