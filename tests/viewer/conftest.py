import time
from pathlib import Path

import pytest

from app.results import parse_result
from app.scenario import load_scenario
from app.solve import solve_result, solve_scenario
from app.viewer.commands import Run
from app.viewer.server import ViewerApp, ViewerConfig

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="session")
def resist_document():
    """The real result document of examples/resist_convex.json (solved once, about a second)."""
    return solve_scenario(load_scenario(EXAMPLES / "resist_convex.json"))


@pytest.fixture(scope="session")
def pickup_document():
    """The real result document of examples/pickup_sphere.json (solved once, about five seconds)."""
    return solve_scenario(load_scenario(EXAMPLES / "pickup_sphere.json"))


def canned_solve(document):
    """A solve function returning the result of `document` after reporting progress, like solve_result."""
    result = parse_result(document)

    def solve(scenario, progress=None):
        if progress is not None:
            progress("squeeze", 0.5)
        return result

    return solve


def start_viewer(tmp_path, solve=solve_result, scenario=EXAMPLES / "resist_convex.json"):
    app = ViewerApp(ViewerConfig(port=0, scenario=scenario, saved_dir=tmp_path / "saved"), solve=solve)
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
    app = start_viewer(tmp_path, solve=canned_solve(resist_document))
    yield app
    app.stop()


@pytest.fixture
def pickup_viewer(tmp_path, pickup_document):
    """A viewer on examples/pickup_sphere.json, already Run, showing the pickup result (canned)."""
    app = start_viewer(tmp_path, solve=canned_solve(pickup_document), scenario=EXAMPLES / "pickup_sphere.json")
    run_to_completion(app.session)
    yield app
    app.stop()
