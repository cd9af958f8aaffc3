"""Reliability goal #13: SIGKILL concurrent store writers N times; integrity and acknowledged writes.

Each round starts the writers (subprocesses committing audited changes through app.server.db:
WAL, synchronous=FULL, BEGIN IMMEDIATE), kills them all with SIGKILL after a random delay, and checks
the file with the stdlib sqlite3: integrity_check = ok, no acknowledged write lost, no torn
transaction. Stops at the first failure (exit 1).

    .venv/bin/python bench/crash_loop.py --kills 1000 [--writers 2] [--max-delay 0.25] [--seed 0] [--dir DIR]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
from pathlib import Path

from app.server.crash_loop import CrashLoopFailure, run_crash_loop


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=1000)
    parser.add_argument("--writers", type=int, default=2)
    parser.add_argument("--max-delay", type=float, default=0.25, help="kill after uniform(0, this) s of writing")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dir", type=Path, help="keep the store here (default: a temporary folder)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    with tempfile.TemporaryDirectory(prefix="crash-loop-") as scratch:
        directory = args.dir or Path(scratch)
        try:
            stats = run_crash_loop(directory, args.kills, writers=args.writers, max_delay_s=args.max_delay,
                                   seed=args.seed)
        except CrashLoopFailure as failure:
            print(f"FAILED: {failure}")
            return 1
    print(json.dumps({**stats.summary(), "writers": args.writers, "max_delay_s": args.max_delay, "seed": args.seed}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
