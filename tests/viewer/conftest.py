import time
from pathlib import Path

import pytest

from app.scenario import load_scenario
from app.solve import solve_scenario
from app.solve_pool import SolveLimits
from app.viewer.commands import Run
from app.viewer.server import ViewerApp, ViewerConfig
from tests.viewer.solves import CannedSolve

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="session")
def resist_document():
    """The real result document of examples/resist_convex.json (solved once, about a second)."""
    return solve_scenario(load_scenario(EXAMPLES / "resist_convex.json"))


@pytest.fixture(scope="session")
def pickup_document():
    """The real result document of examples/pickup_sphere.json (solved once, about five seconds)."""
    return solve_scenario(load_scenario(EXAMPLES / "pickup_sphere.json"))


def start_viewer(tmp_path, solve=None, scenario=EXAMPLES / "resist_convex.json", limits=SolveLimits()):
    """A viewer with a solve pool of its own under `limits`; Run calls `solve` (default: the real solver)."""
    config = ViewerConfig(port=0, scenario=scenario, saved_dir=tmp_path / "saved", solve_limits=limits)
    app = ViewerApp(config, solve=solve)
    assert app.session.wait_idle(20.0)
    return app


def run_to_completion(session, timeout_s=30.0):
    """Submit Run and wait until the solve has finished and its result is shown."""
    session.submit(Run())
    assert session.wait_idle(timeout_s)
    deadline = time.monotonic() + timeout_s
    while session.job is not None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert session.job is None, "the solve did not finish in time"
    assert session.wait_idle(timeout_s)


@pytest.fixture
def viewer(tmp_path, resist_document):
    """A viewer on 127.0.0.1, an OS-chosen port, whose Run returns the resist_convex result at once."""
    app = start_viewer(tmp_path, solve=CannedSolve.of(resist_document))
    yield app
    app.stop()


@pytest.fixture
def pickup_viewer(tmp_path, pickup_document):
    """A viewer on examples/pickup_sphere.json, already Run, showing the pickup result (canned)."""
    app = start_viewer(tmp_path, solve=CannedSolve.of(pickup_document), scenario=EXAMPLES / "pickup_sphere.json")
    run_to_completion(app.session)
    yield app
    app.stop()
