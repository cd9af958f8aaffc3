"""Run one benchmark case in a fresh process, so that its peak memory (ru_maxrss) is its own."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from typing import Any


def in_fresh_process(case: Callable[..., None], *args: Any) -> dict:
    """``case(*args, queue)`` in a spawned process; returns the one dict it puts on ``queue``."""
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=case, args=(*args, queue))
    process.start()
    result = queue.get()
    process.join()
    return result
