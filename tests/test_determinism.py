"""The same scenario gives the same events, status and numbers whatever the BLAS thread count.

Each solve runs in a fresh interpreter with OPENBLAS_NUM_THREADS (and OMP_NUM_THREADS) set, since
OpenBLAS reads them once at start-up; the engine itself runs single-threaded (`advance_solid`), but
the factorisation and the K⁺ columns are computed with the threads given.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ["pickup_sphere.json", "resist_convex.json"]
SUMMARY = """
import json, sys
from app.scenario import load_scenario
from app.solve import solve_scenario
out = {}
for name in sys.argv[1:]:
    result = solve_scenario(load_scenario("examples/" + name))
    out[name] = {
        "status": result["status"],
        "events": [[e["type"], e.get("body", e.get("finger")), e["node"], e["parameter"]] for e in result["events"]],
        "numbers": {key: result.get(key) for key in ("lift_depth", "release_height", "work")},
    }
print(json.dumps(out))
"""


def solve_with_threads(threads: int) -> dict:
    environment = {**os.environ, "OPENBLAS_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}
    completed = subprocess.run(
        [sys.executable, "-c", SUMMARY, *EXAMPLES], cwd=ROOT, env=environment, capture_output=True, text=True, timeout=600
    )
    assert completed.returncode == 0, completed.stderr
    return json.loads(completed.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def by_threads():
    return {threads: solve_with_threads(threads) for threads in (1, 2)}


@pytest.mark.parametrize("name", EXAMPLES)
def test_one_and_two_blas_threads_give_the_same_events_status_and_numbers(by_threads, name):
    one, two = by_threads[1][name], by_threads[2][name]
    assert one["status"] == two["status"]
    assert [event[:3] for event in one["events"]] == [event[:3] for event in two["events"]]
    for a, b in zip(one["events"], two["events"]):
        assert a[3] == pytest.approx(b[3], rel=1e-9, abs=1e-12)  # event parameters, m
    for key, value in one["numbers"].items():
        other = two["numbers"][key]
        if isinstance(value, dict):
            assert value.keys() == other.keys()
            assert all(value[k] == pytest.approx(other[k], rel=1e-9) for k in value)
        elif isinstance(value, float):
            assert value == pytest.approx(other, rel=1e-9)
        else:
            assert value == other
