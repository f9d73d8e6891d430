"""Latency histogram and deadline summary."""

from __future__ import annotations

import pytest

from ecu_runtime.runtime.timing import DeadlineMonitor, LatencyHistogram


def test_percentiles_within_one_bin():
    histogram = LatencyHistogram()
    for i in range(1, 1001):
        histogram.add(i * 1e-5)  # 10 µs … 10 ms
    assert histogram.percentile(50) == pytest.approx(5.0e-3, abs=2e-5)
    assert histogram.percentile(99) == pytest.approx(9.9e-3, abs=2e-5)
    assert histogram.max_s == pytest.approx(1e-2)


def test_overflow_bin_keeps_exact_max():
    histogram = LatencyHistogram()
    histogram.add(0.5)
    assert histogram.max_s == 0.5
    assert histogram.percentile(100) == 0.5


def test_monitor_summary_counts_overruns_and_skips():
    monitor = DeadlineMonitor()
    monitor.record(0.001, 20e-6)
    monitor.record_overrun(2)
    summary = monitor.summary()
    assert (summary.steps, summary.overruns, summary.skipped_releases) == (1, 1, 2)
    assert summary.lateness_max_ms == pytest.approx(1.0)
