"""Crash loop for the store (reliability goal #13): writers killed with SIGKILL, then checked.

A writer is a subprocess (``python -m bench.crash_loop writer --database PATH``) that opens the
store through ``app.server.db`` (WAL, synchronous=FULL, foreign_keys, BEGIN IMMEDIATE), checks the
pragmas as the server does at boot, and commits audited changes in a bounded loop: each transaction
inserts a scenario row, its audit row (``app.server.audit``) and bumps a shared counter row. Only
after ``commit()`` returns does it write ``ack <audit id> <scenario id>`` on stdout.

Each round starts the writers, SIGKILLs them all after a random delay, then opens the file with the
stdlib ``sqlite3`` (an oracle independent of the app's layer) and checks: ``PRAGMA integrity_check``
is ``ok``, ``foreign_key_check`` is empty, every acknowledged audit row and its scenario exist, and
the three tables agree (no torn transaction: scenarios = audit rows = counter - 1). The run stops at
the first failure (exit 1). ``tests/server/test_crash_loop.py`` runs a bounded loop; the full one is

    .venv/bin/python -m bench.crash_loop --kills 1000 [--writers 2] [--max-delay 0.25] [--seed 0] [--dir DIR]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import random
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)

COUNTER_NAME = "crash-loop-counter"
WRITER_PREFIX = "crash-writer-"
AUDIT_CLIENT = "crash-loop"
WRITER_MAX_COMMITS = 1_000_000
READY_TIMEOUT_S = 30.0
WAIT_TIMEOUT_S = 10.0
REPO = Path(__file__).resolve().parents[1]


class CrashLoopFailure(AssertionError):
    """After a kill the store was corrupt, or an acknowledged write was missing or torn."""


@dataclass(frozen=True)
class Ack:
    audit_id: int
    scenario_id: int


@dataclass
class CrashLoopStats:
    kills: int = 0
    acknowledged: int = 0
    committed: int = 0
    kills_after_first_ack: int = 0
    max_wal_bytes: int = 0
    max_check_s: float = 0.0
    elapsed_s: float = 0.0
    delays_s: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, float | int]:
        return {
            "kills": self.kills,
            "acknowledged_commits": self.acknowledged,
            "commits_found": self.committed,
            "committed_not_acknowledged": self.committed - self.acknowledged,
            "kills_after_first_ack": self.kills_after_first_ack,
            "max_wal_bytes": self.max_wal_bytes,
            "max_check_s": round(self.max_check_s, 4),
            "elapsed_s": round(self.elapsed_s, 2),
        }


def sqlite_url(path: Path) -> str:
    return f"sqlite:///{path}"


def prepare_store(path: Path) -> None:
    """Create the schema with the app's migrations and the shared counter row."""
    from app.server import migrate
    from app.server.db import check_durability, open_database
    from app.server.models import ScenarioRow

    database = open_database(sqlite_url(path))
    try:
        migrate.upgrade(database)
        check_durability(database)
        with database.write_sessions() as session, session.begin():
            session.add(ScenarioRow(name=COUNTER_NAME, document="{}", version=1))
    finally:
        database.dispose()


def run_writer(path: Path, writer_id: int, seed: int, max_commits: int) -> int:
    """The writer subprocess body: commit audited changes until killed (or max_commits)."""
    from sqlalchemy import update

    from app.server.audit import audit
    from app.server.db import check_durability, open_database
    from app.server.models import ScenarioRow

    rng = random.Random(seed)
    database = open_database(sqlite_url(path))
    check_durability(database)
    out = sys.stdout
    out.write("ready\n")
    out.flush()
    # Wait for "go" so that a writer still opening the store is not starved by one already writing.
    if sys.stdin.readline().strip() != "go":
        return 1
    for seq in range(max_commits):
        # Documents of 0.1-8 KiB so transactions span several pages and the WAL checkpoints often.
        document = json.dumps({"writer": writer_id, "seq": seq, "pad": "x" * rng.randrange(100, 8192)})
        with database.write_sessions() as session, session.begin():
            row = ScenarioRow(name=f"{WRITER_PREFIX}{writer_id}-{os.getpid()}-{seq}", document=document)
            session.add(row)
            session.flush()
            entry = audit(
                session,
                "scenario.create",
                actor=None,
                actor_name="crash-writer",
                target_type="scenario",
                target_id=row.id,
                client=AUDIT_CLIENT,
                seq=seq,
            )
            session.execute(update(ScenarioRow).where(ScenarioRow.name == COUNTER_NAME).values(version=ScenarioRow.version + 1))
            session.flush()
        out.write(f"ack {entry.id} {row.id}\n")
        out.flush()
    database.dispose()
    return 0


class _Writer:
    """One writer subprocess; a thread drains its stdout so the pipe never blocks it."""

    def __init__(self, path: Path, writer_id: int, seed: int) -> None:
        command = [
            sys.executable,
            "-m",
            "bench.crash_loop",
            "writer",
            "--database",
            str(path),
            "--writer-id",
            str(writer_id),
            "--seed",
            str(seed),
        ]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
        self.process = subprocess.Popen(
            command, cwd=REPO, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.ready = threading.Event()
        self.acks: list[Ack] = []
        self.other: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            if not line.endswith("\n"):
                continue  # cut off by the kill: not an acknowledgement
            parts = line.split()
            if parts == ["ready"]:
                self.ready.set()
            elif len(parts) == 3 and parts[0] == "ack":
                self.acks.append(Ack(int(parts[1]), int(parts[2])))
            else:
                self.other.append(line.rstrip("\n"))

    def go(self) -> None:
        assert self.process.stdin is not None
        self.process.stdin.write("go\n")
        self.process.stdin.flush()

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)

    def kill_and_collect(self) -> list[Ack]:
        self.kill()
        self.process.wait(timeout=WAIT_TIMEOUT_S)
        self.reader.join(timeout=WAIT_TIMEOUT_S)
        stderr = self.process.stderr.read() if self.process.stderr is not None else ""
        for stream in (self.process.stdin, self.process.stdout, self.process.stderr):
            if stream is not None:
                stream.close()
        if self.process.returncode != -signal.SIGKILL or self.other:
            raise CrashLoopFailure(f"writer ended with {self.process.returncode} before the kill: {self.other[-5:]} {stderr[-2000:]}")
        return self.acks


def check_store(path: Path, acked: list[Ack]) -> list[str]:
    """Problems found in the store after a crash (empty = fine); opens it with stdlib sqlite3."""
    problems: list[str] = []
    connection = sqlite3.connect(path, timeout=WAIT_TIMEOUT_S)
    try:
        try:
            integrity = [row[0] for row in connection.execute("PRAGMA integrity_check")]
        except sqlite3.DatabaseError as error:
            return [f"integrity_check: {error}"]
        if integrity != ["ok"]:
            return [f"integrity_check: {integrity[:10]}"]
        foreign = connection.execute("PRAGMA foreign_key_check").fetchall()
        if foreign:
            problems.append(f"foreign_key_check: {foreign[:10]}")
        mode = connection.execute("PRAGMA journal_mode").fetchone()[0]
        if mode != "wal":
            problems.append(f"journal_mode is {mode}, not wal")
        audits = dict(connection.execute("SELECT id, target_id FROM audit_events WHERE client = ?", (AUDIT_CLIENT,)))
        scenarios = {
            row[0] for row in connection.execute("SELECT id FROM scenarios WHERE name LIKE ?", (WRITER_PREFIX + "%",)) if row[0] is not None
        }
        counter = connection.execute("SELECT version FROM scenarios WHERE name = ?", (COUNTER_NAME,)).fetchone()
    finally:
        connection.close()
    for ack in acked:
        if audits.get(ack.audit_id) != ack.scenario_id:
            problems.append(f"acknowledged audit row {ack.audit_id} (scenario {ack.scenario_id}) is missing")
        if ack.scenario_id not in scenarios:
            problems.append(f"acknowledged scenario {ack.scenario_id} is missing")
    if set(audits.values()) != scenarios:
        problems.append(f"torn transactions: {len(scenarios)} scenarios vs {len(audits)} audit rows")
    if counter is None or counter[0] - 1 != len(scenarios):
        problems.append(f"counter {counter} does not match {len(scenarios)} committed scenarios")
    return problems[:20]


def _committed(path: Path) -> int:
    connection = sqlite3.connect(path, timeout=WAIT_TIMEOUT_S)
    try:
        return connection.execute("SELECT count(*) FROM audit_events WHERE client = ?", (AUDIT_CLIENT,)).fetchone()[0]
    finally:
        connection.close()


def run_crash_loop(directory: Path, kills: int, *, writers: int = 2, max_delay_s: float = 0.25, seed: int = 0) -> CrashLoopStats:
    """Kill ``writers`` concurrent writers ``kills`` times; raise CrashLoopFailure on the first problem."""
    rng = random.Random(seed)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "crash-loop.sqlite3"
    prepare_store(path)
    stats = CrashLoopStats()
    acked: list[Ack] = []
    began = time.perf_counter()
    for kill in range(kills):
        running = [_Writer(path, index, rng.randrange(2**32)) for index in range(writers)]
        try:
            for writer in running:
                if not writer.ready.wait(READY_TIMEOUT_S):
                    raise CrashLoopFailure(f"writer not ready within {READY_TIMEOUT_S} s")
            for writer in running:
                writer.go()
            delay = rng.uniform(0.0, max_delay_s)
            stats.delays_s.append(delay)
            time.sleep(delay)
        finally:
            for writer in running:
                writer.kill()
            new = [ack for writer in running for ack in writer.kill_and_collect()]
        wal = path.with_name(path.name + "-wal")
        stats.max_wal_bytes = max(stats.max_wal_bytes, wal.stat().st_size if wal.exists() else 0)
        acked.extend(new)
        stats.kills += 1
        stats.kills_after_first_ack += bool(new)
        started = time.perf_counter()
        problems = check_store(path, acked)
        stats.max_check_s = max(stats.max_check_s, time.perf_counter() - started)
        if problems:
            raise CrashLoopFailure(f"after kill {kill + 1}: {problems}")
        log.debug("kill %d: %d new acknowledged commits", kill + 1, len(new))
    stats.acknowledged = len(acked)
    stats.committed = _committed(path)
    stats.elapsed_s = time.perf_counter() - began
    return stats


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["writer"]:
        writer = argparse.ArgumentParser(prog="python -m bench.crash_loop writer", description="commit audited changes until killed")
        writer.add_argument("--database", type=Path, required=True)
        writer.add_argument("--writer-id", type=int, default=0)
        writer.add_argument("--seed", type=int, default=0)
        writer.add_argument("--max-commits", type=int, default=WRITER_MAX_COMMITS)
        args = writer.parse_args(argv[1:])
        return run_writer(args.database, args.writer_id, args.seed, args.max_commits)
    parser = argparse.ArgumentParser(prog="python -m bench.crash_loop", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--kills", type=int, default=1000)
    parser.add_argument("--writers", type=int, default=2)
    parser.add_argument("--max-delay", type=float, default=0.25, help="kill after uniform(0, this) s of writing")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dir", type=Path, help="keep the store here (default: a temporary folder)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    with tempfile.TemporaryDirectory(prefix="crash-loop-") as scratch:
        directory = args.dir or Path(scratch)
        try:
            stats = run_crash_loop(directory, args.kills, writers=args.writers, max_delay_s=args.max_delay, seed=args.seed)
        except CrashLoopFailure as failure:
            print(f"FAILED: {failure}")
            return 1
    print(json.dumps({**stats.summary(), "writers": args.writers, "max_delay_s": args.max_delay, "seed": args.seed}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
