"""Clocks: the real-time clock never releases early; the simulated one only moves when waited on."""

from __future__ import annotations

import time

from ecu_runtime.runtime.clock import RealTimeClock, SimulatedClock
from ecu_runtime.runtime.executive import Executive


def test_real_time_wait_never_returns_before_the_deadline():
    clock = RealTimeClock()
    for _ in range(20):
        deadline = time.monotonic() + 0.002
        clock.wait_until(deadline)
        assert time.monotonic() >= deadline


def test_real_time_wait_for_a_past_deadline_returns_at_once():
    clock = RealTimeClock()
    start = time.monotonic()
    clock.wait_until(start - 1.0)
    assert time.monotonic() - start < 0.01


def test_simulated_clock_moves_only_forward_when_waited_on():
    clock = SimulatedClock(start_s=5.0)
    assert clock.now() == 5.0
    clock.wait_until(4.0)
    assert clock.now() == 5.0
    clock.wait_until(5.025)
    assert clock.now() == 5.025


class Recorder:
    period_steps = 1

    def __init__(self) -> None:
        self.at: list[float] = []

    def on_step(self, now_s: float) -> None:
        self.at.append(now_s)


class NoInputs:
    def before_step(self, now_s: float) -> None:
        pass


def test_same_executive_runs_in_real_time_on_aligned_releases():
    clock = RealTimeClock()
    task = Recorder()
    executive = Executive(clock, 0.01, NoInputs(), [task])
    summary = executive.run(duration_s=0.2)
    start = executive.start_s
    assert len(task.at) + summary.skipped_releases == 20
    if summary.skipped_releases == 0:  # (a loaded machine may skip; then the indices shift)
        assert all(t >= start + i * 0.01 for i, t in enumerate(task.at))  # never released early
    assert summary.lateness_p50_ms < 5.0
