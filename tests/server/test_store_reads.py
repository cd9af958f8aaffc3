"""Database.read: where the hot reads run (event loop on SQLite, thread pool on a server database), same answers."""

from __future__ import annotations

import asyncio
import dataclasses
import threading

from sqlalchemy import func, select

from app.server.db import open_database
from app.server.models import ScenarioRow


def test_sqlite_reads_run_on_the_calling_thread_and_server_database_reads_in_a_worker(app_console):
    services = app_console.client.app.state.services
    assert services.database.read_placement == "event_loop"
    assert open_database("postgresql+psycopg://softgrasp@127.0.0.1/softgrasp").read_placement == "thread_pool"

    def count_scenarios(connection, seen_threads: list[threading.Thread]) -> int:
        seen_threads.append(threading.current_thread())
        return connection.scalar(select(func.count()).select_from(ScenarioRow))

    async def read_with(placement: str) -> tuple[int, threading.Thread, threading.Thread]:
        seen: list[threading.Thread] = []
        database = dataclasses.replace(services.database, read_placement=placement)
        count = await database.read(count_scenarios, seen)
        return count, seen[0], threading.current_thread()

    in_loop, loop_reader, loop_thread = asyncio.run(read_with("event_loop"))
    pooled, pool_reader, caller = asyncio.run(read_with("thread_pool"))
    assert in_loop == pooled >= 1
    assert loop_reader is loop_thread
    assert pool_reader is not caller


def test_every_small_read_answers_the_same_from_the_event_loop_and_from_the_thread_pool(app_console):
    """The hot reads (and /info, /auth/me), on a store holding a run and an execution, found and not found."""
    client, admin = app_console.client, app_console.admin
    run_id = app_console.solved_run()
    trajectory = app_console.trajectory(run_id)
    approval = app_console.approve(trajectory).json()
    execution = app_console.execute(approval["id"], trajectory["sha256"], "store-reads-1").json()
    app_console.wait_execution(execution["id"])
    scenario_id = app_console.scenario_id("resist_convex")
    paths = [
        "/api/v1/info",
        "/api/v1/auth/me",
        "/api/v1/scenarios",
        f"/api/v1/scenarios/{scenario_id}/meshes",
        "/api/v1/scenarios/999999/meshes",
        "/api/v1/runs",
        f"/api/v1/runs/{run_id}",
        "/api/v1/runs/999999",
        "/api/v1/executions",
        f"/api/v1/executions/{execution['id']}",
        "/api/v1/executions/999999",
    ]

    def answers() -> list[tuple[int, object]]:
        return [(response.status_code, response.json()) for response in (client.get(path, headers=admin) for path in paths)]

    services = client.app.state.services
    from_the_loop = answers()
    services.database = dataclasses.replace(services.database, read_placement="thread_pool")
    from_the_pool = answers()
    assert from_the_loop == from_the_pool
    statuses = dict(zip(paths, (status for status, _ in from_the_loop)))
    assert [statuses.pop(path) for path in [p for p in paths if "999999" in p]] == [404, 404, 404]
    assert set(statuses.values()) == {200}
    execution_read = from_the_loop[paths.index(f"/api/v1/executions/{execution['id']}")][1]
    assert execution_read["state"] == "succeeded" and execution_read["trajectory_sha256"] == trajectory["sha256"]
