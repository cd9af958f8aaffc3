"""A plan's simulations on a LocalCluster of 2 worker processes: the serial run's outcomes bit for bit (so its
ranking), a worker killed mid-plan without losing a candidate, and an unreachable scheduler refused in seconds.
One cluster for the module (its start-up is a few seconds)."""

import json
import os
import signal
import socket
import time
from pathlib import Path

import pytest

from app.plan import PlanError, PlanSettings, SchedulerUnreachable, rank_outcomes, screen_scenario, simulate_serially
from app.plan_dask import SCHEDULER_SETTING, dask_client, scheduler_address, simulate_distributed
from app.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[1]
CANDIDATES = 10


@pytest.fixture(scope="module")
def screening():
    document = json.loads((ROOT / "examples" / "resist_convex.json").read_text())
    document["object"]["edge_length"] = 0.008
    return screen_scenario(parse_scenario(document), PlanSettings(top=CANDIDATES))


@pytest.fixture(scope="module")
def serial(screening):
    return simulate_serially(screening.scenario, screening.candidates(CANDIDATES))


@pytest.fixture(scope="module")
def client():
    with dask_client(workers=2) as client:
        yield client


def test_two_workers_give_the_serial_outcomes_and_ranking(client, screening, serial):
    assert len(client.scheduler_info(n_workers=-1)["workers"]) == 2
    calls = []
    distributed = simulate_distributed(client, screening.scenario, screening.candidates(CANDIDATES), lambda *call: calls.append(call))
    assert [(o.candidate, o.status, o.reason, o.work, o.counts) for o in distributed] == [
        (o.candidate, o.status, o.reason, o.work, o.counts) for o in serial
    ]
    assert [o.candidate for o in rank_outcomes(distributed)] == [o.candidate for o in rank_outcomes(serial)]
    assert [call[:2] for call in calls] == [(k, CANDIDATES) for k in range(1, CANDIDATES + 1)]
    assert {o.status for o in serial} & {"resisted"}


def test_a_worker_killed_mid_plan_loses_no_candidate(client, screening, serial):
    killed = []

    def kill_a_busy_worker(outcome):
        if killed:
            return
        busy = [address for address, keys in client.processing().items() if keys]
        pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
        os.kill(pid, signal.SIGKILL)
        killed.append((pid, len(client.processing()[busy[0]])))

    # Another name, other task keys: the scheduler computes every candidate again instead of handing back the results.
    scenario = screening.scenario.model_copy(update={"name": "killed-worker run"})
    outcomes = simulate_distributed(client, scenario, screening.candidates(CANDIDATES), on_result=kill_a_busy_worker)
    ((pid, tasks_it_held),) = killed
    assert tasks_it_held > 0
    assert [(o.candidate, o.status, o.reason, o.work) for o in outcomes] == [(o.candidate, o.status, o.reason, o.work) for o in serial]
    deadline = time.monotonic() + 60
    while len(client.scheduler_info(n_workers=-1)["workers"]) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)  # the nanny restarts the killed worker
    assert pid not in client.run(os.getpid).values()


def test_an_unreachable_scheduler_is_a_typed_error_within_seconds():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    started = time.perf_counter()
    with pytest.raises(SchedulerUnreachable, match=f"tcp://127.0.0.1:{port}"):
        with dask_client(f"tcp://127.0.0.1:{port}"):
            pass
    assert time.perf_counter() - started < 10
    with pytest.raises(PlanError, match="tcp://HOST:8786"):
        with dask_client("127.0.0.1:8786"):
            pass
    with pytest.raises(PlanError, match="at least one worker"):
        with dask_client(workers=0):
            pass


def test_the_scheduler_setting_is_used_when_no_address_is_given(monkeypatch):
    monkeypatch.setenv(SCHEDULER_SETTING, "tcp://cluster:8786")
    assert scheduler_address(None) == "tcp://cluster:8786"
    assert scheduler_address("tcp://other:8786") == "tcp://other:8786"
    monkeypatch.delenv(SCHEDULER_SETTING)
    assert scheduler_address(None) is None


def test_a_pickup_plan_on_two_workers_gives_the_serial_outcomes_bit_for_bit(client):
    from app.plan_pickup import rank_pickup_outcomes, screen_pickup_scenario, simulate_pickup_candidate
    from app.scenario import load_scenario

    scenario = load_scenario(ROOT / "examples" / "pickup_sphere.json")
    screening = screen_pickup_scenario(scenario, PlanSettings(top=3))
    candidates = screening.candidates(3)
    serial = [simulate_pickup_candidate(scenario, candidate) for candidate in candidates]
    distributed = simulate_distributed(client, scenario, candidates)
    assert [(o.candidate, o.status, o.reason, o.lift_depth, o.release_height, o.squeeze_force) for o in distributed] == [
        (o.candidate, o.status, o.reason, o.lift_depth, o.release_height, o.squeeze_force) for o in serial
    ]
    assert [o.candidate for o in rank_pickup_outcomes(distributed)] == [o.candidate for o in rank_pickup_outcomes(serial)]
