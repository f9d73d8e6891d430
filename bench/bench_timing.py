"""Shared by the bench scripts: time a call many times and print median, p99 and max in µs."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def time_calls(call: Callable[[int], object], count: int) -> list[int]:
    """Nanoseconds of each of `count` calls of `call(k)`."""
    samples = []
    clock = time.perf_counter_ns
    for k in range(count):
        start = clock()
        call(k)
        samples.append(clock() - start)
    return samples


def report(name: str, samples_ns: list[int], width: int = 40) -> None:
    us = np.asarray(samples_ns) / 1000.0
    median, p99 = np.percentile(us, [50, 99])
    print(f"{name:<{width}} median {median:8.2f} µs   p99 {p99:8.2f} µs   max {us.max():9.2f} µs", end="")
    print(f"   (n={len(us)})")
