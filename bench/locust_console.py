"""Locust user for `bench/bench_console.py`: authenticated mixed reads, no think time (locust's default).

The read paths and the bearer header come from the environment (CONSOLE_READ_PATHS, comma-separated,
and CONSOLE_AUTHORIZATION); every user walks the paths in turn from its own starting point.
"""

import itertools
import os

from locust import FastHttpUser, task

READ_PATHS = os.environ["CONSOLE_READ_PATHS"].split(",")
HEADERS = {"Authorization": os.environ["CONSOLE_AUTHORIZATION"]}
starts = itertools.count()


class ConsoleReader(FastHttpUser):
    def on_start(self) -> None:
        start = next(starts) % len(READ_PATHS)
        self.paths = itertools.cycle(READ_PATHS[start:] + READ_PATHS[:start])

    @task
    def read(self) -> None:
        self.client.get(next(self.paths), headers=HEADERS, name="mixed reads")
