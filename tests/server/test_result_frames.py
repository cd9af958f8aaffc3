"""A run's result in the result store, not in its row: the files, the summary, the frames page by page and
frame k whole (bit for bit the store's), their bounds, and a result whose files were lost or damaged."""

from __future__ import annotations

import hashlib
import json
import sqlite3

import jsonschema_rs
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.server.main import create_app
from app.store import open_store, store_path
from tests.server.console import ADMIN_PASSWORD, console, fast_settings, slow_scenario


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """A console with a solved resist_convex run: (console, run id, data directory)."""
    data = tmp_path_factory.mktemp("frames") / "data"
    with console(fast_settings(data)) as running:
        yield running, running.solved_run(), data


def test_the_result_is_a_file_pair_and_the_row_holds_no_frame_field(solved):
    running, run_id, data = solved
    with sqlite3.connect(data / "softgrasp.sqlite3") as connection:
        result, path, sha256 = connection.execute("SELECT result, result_path, result_sha256 FROM runs WHERE id = ?", (run_id,)).fetchone()
        assert connection.execute("SELECT count(*) FROM runs WHERE result LIKE '%displacements%'").fetchone() == (0,)
    assert result is None and path == f"results/run-{run_id}.json"
    summary = data / path
    assert hashlib.sha256(summary.read_bytes()).hexdigest() == sha256 and store_path(summary).is_file()
    served = running.client.get(f"/api/v1/runs/{run_id}/result", headers=running.admin)
    assert served.status_code == 200 and served.content == summary.read_bytes()  # exactly as written
    document = served.json()
    assert document["schema"] == 2 and document["store"]["file"] == f"run-{run_id}.h5"
    assert all("displacements" not in frame for frame in document["frames"])
    published = running.client.get("/api/v1/openapi.json").json()
    assert jsonschema_rs.validator_for({"$ref": "#/components/schemas/ResultDocument", "components": published["components"]}).is_valid(
        document
    )


def test_frame_pages_give_each_frame_once_and_are_bounded(solved):
    running, run_id, data = solved
    client, admin = running.client, running.admin
    frames = json.loads((data / f"results/run-{run_id}.json").read_text())["frames"]
    pages, offset = [], 0
    while True:
        page = client.get(f"/api/v1/runs/{run_id}/frames", headers=admin, params={"offset": offset, "limit": 4}).json()
        assert page["count"] == len(frames) and len(page["data"]) <= 4
        if not page["data"]:
            break
        pages += page["data"]
        offset += len(page["data"])
    assert [(f["index"], f["phase"], f["parameter"], f["events"]) for f in pages] == [
        (k, f["phase"], f["parameter"], f["events"]) for k, f in enumerate(frames)
    ]
    first = client.get(f"/api/v1/runs/{run_id}/frames", headers=admin).json()
    assert len(first["data"]) == min(100, len(frames))  # the default page
    assert len(client.get(f"/api/v1/runs/{run_id}/frames", headers=admin, params={"limit": 1000}).json()["data"]) == len(frames)
    for params in ({"limit": 1001}, {"limit": 0}, {"offset": -1}):
        refused = client.get(f"/api/v1/runs/{run_id}/frames", headers=admin, params=params)
        assert refused.status_code == 422, (params, refused.text)
        assert next(iter(params)) in refused.json()["detail"]


def test_frame_k_is_the_stores_frame_bit_for_bit_with_its_contacts(solved):
    running, run_id, data = solved
    client, admin = running.client, running.admin
    with open_store(data / f"results/run-{run_id}.json") as store:
        n = store.n_frames
        for k in (0, n // 2, n - 1):
            answer = client.get(f"/api/v1/runs/{run_id}/frames/{k}", headers=admin)
            assert answer.status_code == 200, answer.text
            frame = answer.json()
            served = np.array(frame["displacements"], dtype=np.float64)
            expected = store.frame(k).displacements
            assert served.shape == expected.shape and served.tobytes() == expected.tobytes()  # bit for bit
            summary = store.summary.frames[k]
            assert (frame["index"], frame["phase"], frame["parameter"], frame["events"]) == (
                k,
                summary.phase,
                summary.parameter,
                summary.events,
            )
            assert frame["contacts"] == [
                {"body": name, "node": c.node, "mode": c.mode, "force": list(c.force)}
                for name, body in summary.bodies.items()
                for c in body.contacts
            ]
    missing = client.get(f"/api/v1/runs/{run_id}/frames/{n}", headers=admin)
    assert missing.status_code == 404 and f"frame {n}" in missing.json()["detail"] and f"{n} frames" in missing.json()["detail"]
    assert client.get(f"/api/v1/runs/{run_id}/frames/-1", headers=admin).status_code == 422
    assert client.get("/api/v1/runs/999999/frames/0", headers=admin).status_code == 404
    assert client.get(f"/api/v1/runs/{run_id}/frames/0").status_code == 401
    viewer = running.user("viewer")
    assert client.get(f"/api/v1/runs/{run_id}/frames/0", headers=viewer).status_code == 200
    assert client.get(f"/api/v1/runs/{run_id}/frames", headers=viewer).status_code == 200


def test_an_unsolved_run_has_no_frames(solved):
    running, _, _ = solved
    run_id = running.start_run(running.create_scenario("slow-frames", slow_scenario())).json()["id"]
    try:
        for path in (f"/api/v1/runs/{run_id}/frames", f"/api/v1/runs/{run_id}/frames/0", f"/api/v1/runs/{run_id}/result"):
            refused = running.client.get(path, headers=running.admin)
            assert refused.status_code == 409 and "has no result" in refused.json()["detail"], (path, refused.text)
    finally:
        running.client.post(f"/api/v1/runs/{run_id}/cancel", headers=running.admin)
        running.wait_run(run_id)
    assert not (running.client.app.state.settings.results_dir / f"run-{run_id}.json").exists()


def login(client: TestClient) -> dict[str, str]:
    response = client.post("/api/v1/auth/token", json={"username": "admin", "password": ADMIN_PASSWORD})
    assert response.status_code == 200, response.text
    return {"Authorization": f"Bearer {response.json()['access_token']}"}


def test_results_survive_a_restart_and_lost_or_damaged_files_are_reported(tmp_path):
    data = tmp_path / "data"
    settings = fast_settings(data)
    with console(settings) as running:
        kept, lost, damaged, replaced = (running.solved_run() for _ in range(4))
        before = running.client.get(f"/api/v1/runs/{kept}/frames/3", headers=running.admin).json()
        interrupted = running.start_run(running.create_scenario("slow", slow_scenario())).json()["id"]
        running.client.post(f"/api/v1/runs/{interrupted}/cancel", headers=running.admin)
        running.wait_run(interrupted)
    results = settings.results_dir
    store_path(results / f"run-{lost}.json").unlink()
    with (results / f"run-{damaged}.h5").open("r+b") as store:  # the same size, other bytes
        store.seek(-100, 2)
        tail = store.read()
        store.seek(-100, 2)
        store.write(bytes(byte ^ 0xFF for byte in tail))
    summary = results / f"run-{replaced}.json"
    summary.write_text(summary.read_text().replace('"resisted"', '"completed"', 1))
    # A crash while run `interrupted` was solving: the row says solving and the worker left its files.
    with sqlite3.connect(data / "softgrasp.sqlite3") as connection:
        connection.execute("UPDATE runs SET state = 'solving', error = NULL WHERE id = ?", (interrupted,))
    for name in (f"run-{interrupted}.json", f".run-{interrupted}.h5.partial"):
        (results / name).write_text("{}")
    with TestClient(create_app(settings, announce=lambda line: None)) as client:
        admin = login(client)
        assert client.get(f"/api/v1/runs/{kept}/frames/3", headers=admin).json() == before
        assert client.get(f"/api/v1/runs/{kept}/result", headers=admin).json()["schema"] == 2
        for run_id, problem in (
            (lost, f"run-{lost}.h5: no such file"),
            (damaged, f"run-{damaged}.h5: its SHA-256 is not the one"),
            (replaced, f"run-{replaced}.json: its SHA-256 is not the one run {replaced} recorded"),
        ):
            for method, path in (
                ("GET", f"/api/v1/runs/{run_id}/result"),
                ("GET", f"/api/v1/runs/{run_id}/frames"),
                ("GET", f"/api/v1/runs/{run_id}/frames/0"),
                ("POST", f"/api/v1/runs/{run_id}/trajectories"),
            ):
                refused = client.request(method, path, headers=admin, json={} if method == "POST" else None)
                assert refused.status_code == 409 and problem in refused.json()["detail"], (path, refused.text)
        after = client.get(f"/api/v1/runs/{interrupted}", headers=admin).json()
        assert after["state"] == "failed" and "stopped before the solve finished" in after["error"]
        assert not any(path.name.startswith((f"run-{interrupted}.", f".run-{interrupted}.")) for path in results.iterdir())
