"""A plan's simulations on Dask (`distributed`): each candidate an independent task.

`dask_client(scheduler, workers)` connects to an existing scheduler (`--scheduler tcp://HOST:8786`, or the
`SOFTGRASP_DASK_SCHEDULER` setting) within `CONNECT_TIMEOUT_S`, or starts a `LocalCluster` of worker processes
sized to the machine, one thread each. `simulate_distributed` sends the scenario once, as a task of its own that
any worker can recompute, and then one task per candidate carrying only the candidate; each worker builds the
scenario's model once (`app.plan.pristine_model`, a process-local cache keyed by the mesh and the material) and
simulates every candidate it is given on a copy of it. A task that raises is retried (`RETRIES`); a task on a
worker that dies is rescheduled by the scheduler on another. The outcomes are the serial run's, bit for bit (one
BLAS thread in every process, each candidate from the same model), so the ranking is the same.

Workers of an existing cluster need softgrasp installed, the same version as the client's.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from typing import TYPE_CHECKING, Any

from app.plan import Candidate, CandidateOutcome, PlanError, Progress, SchedulerUnreachable, simulate_candidate
from app.plan_pickup import PickupOutcome, simulate_pickup_candidate
from app.scenario import AnyScenario, PickupScenario, parse_scenario

if TYPE_CHECKING:
    from distributed import Client

SCHEDULER_SETTING = "SOFTGRASP_DASK_SCHEDULER"
CONNECT_TIMEOUT_S = 3.0
RETRIES = 2
MALLOC_TRIM = "MALLOC_TRIM_THRESHOLD_"


def machine_workers() -> int:
    """One worker per core this process may run on."""
    return max(1, len(os.sched_getaffinity(0)))


def scheduler_address(scheduler: str | None) -> str | None:
    """The scheduler to use: `scheduler`, else the SOFTGRASP_DASK_SCHEDULER setting, else None (a local cluster)."""
    return scheduler or os.environ.get(SCHEDULER_SETTING) or None


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Client]:
    """A client of the scheduler at `scheduler` (SchedulerUnreachable if it does not answer within
    CONNECT_TIMEOUT_S), or of a LocalCluster of `workers` processes (default `machine_workers()`), closed on exit."""
    from distributed import Client, LocalCluster

    if workers is not None and workers < 1:
        raise PlanError(f"--workers {workers}: a cluster needs at least one worker")
    if scheduler is not None and "://" not in scheduler:
        raise PlanError(f"scheduler {scheduler!r}: give an address such as tcp://HOST:8786")
    with _quiet_dask(), ExitStack() as stack:
        if scheduler is None:
            stack.enter_context(_untrimmed_malloc())
            cluster = LocalCluster(
                n_workers=workers or machine_workers(),
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",  # any free port: None does not switch the dashboard off, and 8787 may be taken
                silence_logs=logging.ERROR,
            )
            stack.enter_context(cluster)
            client = Client(cluster, set_as_default=False)
        else:
            try:
                client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
            # Not only OSError and TimeoutError: a port that answers but is not a scheduler's makes Dask read
            # garbage as a frame length (a MemoryError, a ValueError): in every case, no scheduler there.
            except Exception as error:
                raise SchedulerUnreachable(
                    f"no Dask scheduler answered at {scheduler} within {CONNECT_TIMEOUT_S:g} s ({type(error).__name__})"
                ) from None
        with client:
            yield client


@contextmanager
def _untrimmed_malloc() -> Iterator[None]:
    """Local workers without Dask's MALLOC_TRIM_THRESHOLD_=65536: set, it fixes glibc's mmap threshold at 128 KiB,
    so every large temporary of the engine is mapped and faulted in afresh (on the §4.4 mesh 90k page faults and 1.3×
    the CPU time per candidate). A plan's workers live for one plan: malloc may keep its memory. The nanny runs in
    this process and leaks the variable into its environment, which the workers it restarts inherit: it is kept
    out of it while the cluster runs."""
    import dask

    leaked = os.environ.pop(MALLOC_TRIM, None)
    try:
        with dask.config.set({f"distributed.nanny.pre-spawn-environ.{MALLOC_TRIM}": None}):
            yield
    finally:
        if leaked is not None:
            os.environ[MALLOC_TRIM] = leaked


@contextmanager
def _quiet_dask() -> Iterator[None]:
    """Dask's INFO records (the in-process scheduler's start, every key cancelled) only when INFO is logged (-v)."""
    logger = logging.getLogger("distributed")
    level = logger.level
    if not logging.getLogger().isEnabledFor(logging.INFO):
        logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(level)


def load_scenario_text(text: str) -> AnyScenario:
    """The scenario of a plan, parsed on a worker (a task of its own: recomputed if the worker holding it dies)."""
    return parse_scenario(text)


def simulate_task(scenario: AnyScenario, candidate: Candidate) -> CandidateOutcome | PickupOutcome:
    """One candidate on a worker, on the worker's model: Algorithm 1 for a 2D scenario
    (`app.plan.simulate_candidate`), Algorithm 2 for a pickup (`app.plan_pickup.simulate_pickup_candidate`)."""
    if isinstance(scenario, PickupScenario):
        return simulate_pickup_candidate(scenario, candidate)
    return simulate_candidate(scenario, candidate)


def simulate_distributed(
    client: Client,
    scenario: AnyScenario,
    candidates: Sequence[Candidate],
    progress: Progress | None = None,
    on_result: Callable[[Any], None] | None = None,
) -> list[Any]:
    """Every candidate as a task on the client's cluster; the outcomes in the candidates' order.

    progress(done, total, outcome) and on_result(outcome) are called in this process as outcomes arrive.
    """
    from distributed import as_completed

    text = scenario.model_dump_json(by_alias=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    loaded = client.submit(load_scenario_text, text, key=f"softgrasp-plan-scenario-{digest}", retries=RETRIES)
    futures = [
        client.submit(
            simulate_task,
            loaded,
            candidate,
            key=f"softgrasp-plan-{digest}-{candidate.screen_rank}-{candidate.F1}-{candidate.F2}",
            retries=RETRIES,
        )
        for candidate in candidates
    ]
    position = {future.key: k for k, future in enumerate(futures)}
    outcomes: list[Any] = [None] * len(futures)
    done = 0
    for future in as_completed(futures, loop=client.loop):
        outcome = future.result()
        outcomes[position[future.key]] = outcome
        done += 1
        if on_result is not None:
            on_result(outcome)
        if progress is not None:
            progress(done, len(futures), outcome)
    client.cancel([loaded, *futures])
    return [outcome for outcome in outcomes if outcome is not None]
