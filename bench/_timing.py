"""Timing helper shared by the benchmarks (run as scripts: bench/ is on sys.path)."""

from __future__ import annotations

import statistics
import time


def median_time(fn, *, repeat: int, inner: int) -> float:
    """Median over `repeat` batches of the mean time of `inner` calls, seconds."""
    fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - t0) / inner)
    return statistics.median(samples)
