"""Timing shared by the benchmark scripts (each runs as ``python benchmarks/bench_x.py``, so
this folder is on its import path)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

#: Runs of each timed action; the median is reported (the machine is shared and noisy).
REPEATS = 3


def median_run(action: Callable[[], T], repeats: int = REPEATS) -> tuple[float, T]:
    """The median wall time (s) of ``repeats`` runs of ``action``, and the last run's result."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = action()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def median_seconds(action: Callable[[], object], repeats: int = REPEATS) -> float:
    """The median wall time (s) of ``repeats`` runs of ``action``."""
    return median_run(action, repeats)[0]
