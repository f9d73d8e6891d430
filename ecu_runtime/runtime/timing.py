"""Deadline accounting: release lateness, execution time and overruns, in bounded memory.

A deployed runtime runs for days, so latencies go into a fixed histogram (10 µs bins up to
100 ms, one overflow bin) rather than a growing list; percentiles come from the histogram.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HistogramState = tuple[tuple[int, ...], int, float]
DeadlineState = tuple[HistogramState, HistogramState, int, int, int]

BIN_S = 10e-6
N_BINS = 10_000  # up to 100 ms


class LatencyHistogram:
    """Counts of durations in 10 µs bins; exact max, percentile to one bin."""

    def __init__(self) -> None:
        self.counts = [0] * (N_BINS + 1)  # a list: one increment per step, 5x cheaper than numpy's
        self.count = 0
        self.max_s = 0.0

    def add(self, duration_s: float) -> None:
        index = int(duration_s / BIN_S) if duration_s > 0.0 else 0
        self.counts[index if index < N_BINS else N_BINS] += 1
        self.count += 1
        self.max_s = max(self.max_s, duration_s)

    def state(self) -> HistogramState:
        """A copy of the counts, for `restore` (a replay's checkpoint, `replay.following`)."""
        return tuple(self.counts), self.count, self.max_s

    def restore(self, state: HistogramState) -> None:
        counts, self.count, self.max_s = state
        self.counts = list(counts)

    def percentile(self, q: float) -> float:
        """Upper edge of the bin holding the q-th percentile (0 when empty, the max past 100 ms)."""
        if self.count == 0:
            return 0.0
        rank = q / 100.0 * self.count
        index = int(np.searchsorted(np.cumsum(self.counts), rank, side="left"))
        if index >= N_BINS:
            return self.max_s
        return min((index + 1) * BIN_S, self.max_s)


@dataclass(frozen=True)
class TimingSummary:
    steps: int
    overruns: int
    skipped_releases: int
    late_wakeups: int
    """Releases woken a period or more late (run as the latest due one; the others skipped)."""
    lateness_p50_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    execution_p50_us: float
    execution_p99_us: float
    execution_max_us: float


class DeadlineMonitor:
    """What the executive measures about each release of the 25 ms task."""

    def __init__(self) -> None:
        self.lateness = LatencyHistogram()
        self.execution = LatencyHistogram()
        self.overruns = 0
        self.skipped_releases = 0
        self.late_wakeups = 0

    def record(self, lateness_s: float, execution_s: float) -> None:
        self.lateness.add(max(lateness_s, 0.0))
        self.execution.add(execution_s)

    def record_overrun(self, skipped: int) -> None:
        self.overruns += 1
        self.skipped_releases += skipped

    def record_late_wakeup(self, skipped: int) -> None:
        self.late_wakeups += 1
        self.skipped_releases += skipped

    def state(self) -> DeadlineState:
        """Everything measured so far, for `restore` (a replay's checkpoint)."""
        return (
            self.lateness.state(),
            self.execution.state(),
            self.overruns,
            self.skipped_releases,
            self.late_wakeups,
        )

    def restore(self, state: DeadlineState) -> None:
        lateness, execution, self.overruns, self.skipped_releases, self.late_wakeups = state
        self.lateness.restore(lateness)
        self.execution.restore(execution)

    def summary(self) -> TimingSummary:
        return TimingSummary(
            steps=self.execution.count,
            overruns=self.overruns,
            skipped_releases=self.skipped_releases,
            late_wakeups=self.late_wakeups,
            lateness_p50_ms=self.lateness.percentile(50) * 1e3,
            lateness_p99_ms=self.lateness.percentile(99) * 1e3,
            lateness_max_ms=self.lateness.max_s * 1e3,
            execution_p50_us=self.execution.percentile(50) * 1e6,
            execution_p99_us=self.execution.percentile(99) * 1e6,
            execution_max_us=self.execution.max_s * 1e6,
        )
