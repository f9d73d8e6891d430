"""The executive in simulated time: exact period, no drift, overrun skipping, fault containment."""

from __future__ import annotations

import pytest

from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.executive import Executive


class Inputs:
    def __init__(self) -> None:
        self.calls: list[float] = []

    def before_step(self, now_s: float) -> None:
        self.calls.append(now_s)


class Task:
    def __init__(
        self, period_steps: int = 1, cost_s: float = 0.0, clock: SimulatedClock | None = None
    ) -> None:
        self.period_steps = period_steps
        self.cost_s = cost_s
        self.clock = clock
        self.releases: list[float] = []

    def on_step(self, now_s: float) -> None:
        self.releases.append(now_s)
        if self.cost_s and self.clock is not None:  # simulated execution time
            self.clock._now += self.cost_s


def test_releases_are_exact_multiples_of_the_period_without_drift():
    clock = SimulatedClock()
    task = Task()
    Executive(clock, 0.025, Inputs(), [task]).run(duration_s=1000.0)
    assert len(task.releases) == 40_000
    assert task.releases[-1] == 39_999 * 0.025  # k·T, not a sum of 40 000 increments


def test_slower_task_runs_every_nth_release():
    clock = SimulatedClock()
    fast, slow = Task(1), Task(4)
    Executive(clock, 0.025, Inputs(), [fast, slow]).run(duration_s=1.0)
    assert slow.releases == fast.releases[::4]


def test_inputs_are_read_at_every_release_before_tasks():
    clock = SimulatedClock()
    inputs = Inputs()
    Executive(clock, 0.025, inputs, [Task()]).run(duration_s=0.1)
    assert inputs.calls == pytest.approx([0.0, 0.025, 0.05, 0.075])


def test_clock_advances_the_co_simulation_to_each_release():
    advanced: list[float] = []
    clock = SimulatedClock(on_advance=advanced.append)
    Executive(clock, 0.025, Inputs(), [Task()]).run(duration_s=0.1)
    assert advanced == pytest.approx([0.025, 0.05, 0.075])


def test_overrun_skips_to_next_aligned_release_without_catch_up():
    clock = SimulatedClock()
    slow_once = Task()
    executive = Executive(clock, 0.025, Inputs(), [slow_once])

    class Stall:
        period_steps = 1
        done = False

        def on_step(self, now_s: float) -> None:
            if now_s == 0.05 and not self.done:
                self.done = True
                clock._now += 0.06  # simulated execution: ends at 0.11, misses 0.075 and 0.1

    executive.tasks.append(Stall())
    summary = executive.run(duration_s=0.2)
    assert slow_once.releases == pytest.approx([0.0, 0.025, 0.05, 0.125, 0.15, 0.175])
    assert summary.overruns == 1
    assert summary.skipped_releases == 2


def test_task_exception_is_counted_and_the_loop_continues():
    clock = SimulatedClock()
    survivor = Task()

    class Faulty:
        period_steps = 1

        def on_step(self, now_s: float) -> None:
            raise ZeroDivisionError("bad input")

    executive = Executive(clock, 0.025, Inputs(), [Faulty(), survivor])
    executive.run(duration_s=0.1)
    assert executive.faults.count == 4
    assert "ZeroDivisionError" in executive.faults.last
    assert len(survivor.releases) == 4


def test_stop_request_ends_the_run():
    clock = SimulatedClock()
    task = Task()
    Executive(clock, 0.025, Inputs(), [task]).run(stop=lambda: len(task.releases) >= 3)
    assert len(task.releases) == 3


def test_non_positive_period_is_refused():
    with pytest.raises(ValueError, match="period"):
        Executive(SimulatedClock(), 0.0, Inputs(), [])


class LateWakingClock(SimulatedClock):
    """A simulated clock whose waits return late: by `late_s[k]` for the k-th wait."""

    def __init__(self, late_s: dict[int, float]) -> None:
        super().__init__()
        self.late_s = late_s
        self.waits = 0

    def wait_until(self, t_s: float, idle=None) -> None:
        super().wait_until(t_s, idle)
        self._now = max(self._now, t_s + self.late_s.get(self.waits, 0.0))
        self.waits += 1


def test_tasks_are_given_the_release_time_not_the_late_wake_up():
    clock = LateWakingClock({1: 0.004, 2: 0.011})
    inputs, task = Inputs(), Task()
    executive = Executive(clock, 0.025, inputs, [task])
    executive.run(duration_s=0.1)
    assert task.releases == pytest.approx([0.0, 0.025, 0.05, 0.075])
    assert inputs.calls == task.releases
    assert executive.deadlines.summary().lateness_max_ms == pytest.approx(11.0)


def test_a_wake_up_a_period_late_runs_the_latest_due_release_and_skips_the_others():
    """Woken 60 ms late for the release at 25 ms: it runs the one at 75 ms (what is due now), with
    that release's inputs, and never the two it slept through."""
    clock = LateWakingClock({1: 0.060})
    task = Task()
    executive = Executive(clock, 0.025, Inputs(), [task])
    executive.run(duration_s=0.15)
    assert task.releases == pytest.approx([0.0, 0.075, 0.1, 0.125])
    summary = executive.deadlines.summary()
    assert summary.late_wakeups == 1 and summary.skipped_releases == 2 and summary.overruns == 0
