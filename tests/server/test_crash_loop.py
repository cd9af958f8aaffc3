"""Goal #13 (bounded for CI): SIGKILL writer subprocesses that commit through app.server.db, then
check integrity and that every acknowledged write survived. The full run is `python -m bench.crash_loop`."""

from __future__ import annotations

import sqlite3

from bench.crash_loop import Ack, check_store, prepare_store, run_crash_loop


def test_sigkilled_writers_lose_no_acknowledged_write(tmp_path):
    stats = run_crash_loop(tmp_path / "loop", kills=25, writers=2, max_delay_s=0.15, seed=13)
    assert stats.kills == 25
    # The kills must land while writers are committing, not only before their first transaction.
    assert stats.kills_after_first_ack >= 15
    assert stats.acknowledged >= 100
    # A write can be committed but killed before its ack line: at most one per writer per kill.
    assert 0 <= stats.committed - stats.acknowledged <= 2 * stats.kills
    assert stats.max_wal_bytes > 0


def test_the_checker_reports_lost_and_torn_writes(tmp_path):
    path = tmp_path / "store.sqlite3"
    prepare_store(path)
    assert check_store(path, []) == []
    lost = check_store(path, [Ack(audit_id=999, scenario_id=998)])
    assert any("audit row 999" in problem for problem in lost) and any("scenario 998" in problem for problem in lost)
    connection = sqlite3.connect(path)
    with connection:
        connection.execute(
            "INSERT INTO scenarios (name, document, version, created_at, updated_at) "
            "VALUES ('crash-writer-torn', '{}', 1, '2026-01-01', '2026-01-01')"
        )
    connection.close()
    torn = check_store(path, [])
    assert any("torn" in problem for problem in torn) and any("counter" in problem for problem in torn)


def test_the_checker_reports_a_corrupt_file(tmp_path):
    path = tmp_path / "store.sqlite3"
    prepare_store(path)
    connection = sqlite3.connect(path)
    connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    connection.close()
    data = bytearray(path.read_bytes())
    page = 4096
    # Scribble over the pages after the schema page: b-tree pages become garbage.
    for offset in range(page, min(len(data), 6 * page)):
        data[offset] = 0x5A
    path.write_bytes(bytes(data))
    problems = check_store(path, [])
    assert problems and problems[0].startswith("integrity_check")
