"""The cost of one event time, from the wall-clock stamps of an engine's `progress` callback.

Both engines call `progress` once per interval (locate the next event, step to it); the time from one
call to the next is then one event time's work: settling its events, recording the frame, locating the
next. Simultaneous events share one event time. The contact nodes of an interval are those of the
frame it starts from (every body's contacts: the size of the contact system the engine solves).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def interval_seconds(start: float, stamps: Sequence[float]) -> np.ndarray:
    """Wall time of each interval, s, from the time the run started and the `progress` stamps."""
    return np.diff([start, *stamps])


def contacts_per_interval(frames: Sequence, intervals: int) -> list[int]:
    """Contact nodes of the frame each of the last `intervals` intervals starts from."""
    counts = [len(frame.nodes) for frame in frames]
    return counts[-intervals - 1 : -1] if len(counts) > intervals else counts[:intervals]


def by_part(seconds: np.ndarray, contacts: Sequence[int], parts: int = 10) -> list[dict]:
    """Mean ms per event time and mean contact nodes over `parts` consecutive slices of a run."""
    n = min(len(seconds), len(contacts))
    if n < parts:
        return []
    return [
        {"ms": 1e3 * float(np.mean(cost)), "contacts": float(np.mean(count))}
        for cost, count in zip(np.array_split(np.asarray(seconds[:n]), parts), np.array_split(np.asarray(contacts[:n]), parts))
    ]
