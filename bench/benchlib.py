"""Shared helpers of the benchmark scripts: repeated timing and peak memory."""

import resource
import statistics
import time


def peak_mb() -> float:
    """Peak resident set size of this process so far, MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed_runs(fn, runs: int):
    """(median seconds, all seconds, last result) of `runs` calls of fn()."""
    times, out = [], None
    for _ in range(runs):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times, out


def timed(fn, runs: int):
    """(median seconds, last result) of `runs` calls of fn()."""
    median, _, out = timed_runs(fn, runs)
    return median, out
