"""The same code path on PostgreSQL (`--database-url`): migrations, the workflow, the audit triggers.

A throw-away cluster is made with Debian's initdb (the postgresql package, installed by .ci/install)
and served on 127.0.0.1 only, as the postgres user.
"""

from __future__ import annotations

import glob
import os
import shutil
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import psycopg
import pytest

from tests.server.console import console, fast_settings


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def postgres_url() -> Iterator[str]:
    binaries = sorted(glob.glob("/usr/lib/postgresql/*/bin"))
    assert binaries, "PostgreSQL server binaries missing: .ci/install installs the Debian package postgresql"
    bin_dir = Path(binaries[-1])
    # Outside pytest's private (0700, root) temporary tree, so that the postgres user can reach it.
    cluster = Path(tempfile.mkdtemp(prefix="softgrasp-pg-"))
    as_postgres = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    if as_postgres:
        shutil.chown(cluster, "postgres", "postgres")
    subprocess.run(
        [*as_postgres, str(bin_dir / "initdb"), "-D", str(cluster), "-A", "trust", "-U", "postgres", "--no-sync"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    port = free_port()
    server = subprocess.Popen(
        [*as_postgres, str(bin_dir / "postgres"), "-D", str(cluster), "-h", "127.0.0.1", "-p", str(port), "-k", str(cluster)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with psycopg.connect(f"host=127.0.0.1 port={port} user=postgres dbname=postgres", autocommit=True) as connection:
                    connection.execute("CREATE DATABASE softgrasp")
                break
            except psycopg.OperationalError:
                if time.monotonic() > deadline or server.poll() is not None:
                    raise
                time.sleep(0.2)
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/softgrasp"
    finally:
        server.terminate()
        server.wait(timeout=30)
        shutil.rmtree(cluster, ignore_errors=True)


def test_workflow_and_append_only_audit_on_postgresql(tmp_path, postgres_url):
    with console(fast_settings(tmp_path / "data", database_url=postgres_url)) as running:
        info = running.client.get("/api/v1/info", headers=running.admin).json()
        assert info["database"] == "postgresql"
        run_id = running.solved_run()
        trajectory = running.trajectory(run_id, mode="per_interval", speed_m_s=0.01)
        approval = running.approve(trajectory)
        assert approval.status_code == 201, approval.text
        execution = running.execute(approval.json()["id"], trajectory["sha256"], "pg-key-1")
        assert execution.status_code in (201, 202), execution.text
        replay = running.execute(approval.json()["id"], trajectory["sha256"], "pg-key-1")
        assert replay.json()["id"] == execution.json()["id"]
        assert running.audit()
    url = postgres_url.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(url, autocommit=True) as connection:
        actions = {row[0] for row in connection.execute("SELECT action FROM audit_events")}
        assert {"login", "password.change", "run.start", "trajectory.derive", "approval.create", "execution.start"} <= actions
        for statement in ("UPDATE audit_events SET outcome = 'ok'", "DELETE FROM audit_events"):
            with pytest.raises(psycopg.Error, match="append-only"):
                connection.execute(statement)
