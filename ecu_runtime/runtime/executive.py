"""The fixed-step executive: aligned releases, deadline accounting, overrun skipping.

Each release k at t0 + k·T: wait for it on the injected clock (spending the wait in the `idle`
hook, if given, which takes frames as they arrive), run the input stage (drain the frames
received up to now, update validity), then every task whose period divides k, all given the
release time (not the wake-up's, so that timers count the same in real and simulated time). A
step that ends after the next release is an overrun: the executive skips to the next *aligned*
release instead of bursting through the missed ones (a late fuel command is replaced, not
queued); a wake-up a period or more late runs the latest due release and skips the others.
A task that raises is counted and logged, and the loop goes on: bad input never stops it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from ecu_runtime.runtime.clock import Clock, Idle
from ecu_runtime.runtime.timing import DeadlineMonitor, DeadlineState, TimingSummary

log = logging.getLogger(__name__)


class StepTask(Protocol):
    period_steps: int

    def on_step(self, now_s: float) -> None: ...


class InputStage(Protocol):
    def before_step(self, now_s: float) -> None: ...


@dataclass
class TaskFaults:
    count: int = 0
    last: str = ""
    by_task: dict[str, int] = field(default_factory=dict)


ExecutiveState = tuple[int, float | None, TaskFaults, DeadlineState]


class Executive:
    def __init__(
        self,
        clock: Clock,
        period_s: float,
        inputs: InputStage,
        tasks: Sequence[StepTask],
        deadlines: DeadlineMonitor | None = None,
        stopwatch: Callable[[], float] = time.perf_counter,
        idle: Idle | None = None,
        first_release: Callable[[float], float] | None = None,
    ) -> None:
        """`first_release(now)`, if given, places the first release (and with it the grid);
        else it is the time `run` is first called."""
        if period_s <= 0:
            raise ValueError(f"period must be > 0 s, got {period_s}")
        self.clock = clock
        self.period_s = period_s
        self.inputs = inputs
        self.tasks = list(tasks)
        self.deadlines = deadlines if deadlines is not None else DeadlineMonitor()
        self.stopwatch = stopwatch
        self.idle = idle
        self.first_release = first_release
        self.faults = TaskFaults()
        self.release_index = 0
        self.start_s: float | None = None

    def run(self, duration_s: float | None = None, stop: Callable[[], bool] | None = None) -> TimingSummary:
        """Run the releases of the next `duration_s` seconds (all, if None) until `stop()` is True.

        A later call continues the same aligned schedule from the next pending release.
        """
        self.advance(duration_s, stop)
        return self.deadlines.summary()

    def advance(self, duration_s: float | None = None, stop: Callable[[], bool] | None = None) -> None:
        """`run` without the timing summary after it (its percentiles cost a replay that runs a few
        releases at a time, `replay.following`, more than the releases do)."""
        if self.start_s is None:
            now = self.clock.now()
            self.start_s = self.first_release(now) if self.first_release is not None else now
        next_release = self.start_s + self.release_index * self.period_s
        end_s = None if duration_s is None else next_release + duration_s
        while not (stop is not None and stop()):
            release = self.start_s + self.release_index * self.period_s
            if end_s is not None and release >= end_s - 1e-12:
                break
            self.clock.wait_until(release, self.idle)
            self._run_release(release, self.start_s)

    def state(self) -> ExecutiveState:
        """Where the schedule stands, its faults and its deadline figures, for `restore`: a
        replay's checkpoint (`replay.following`); the tasks keep their own."""
        faults = self.faults
        return (
            self.release_index,
            self.start_s,
            TaskFaults(faults.count, faults.last, dict(faults.by_task)),
            self.deadlines.state(),
        )

    def restore(self, state: ExecutiveState) -> None:
        self.release_index, self.start_s, faults, deadlines = state
        self.faults = TaskFaults(faults.count, faults.last, dict(faults.by_task))
        self.deadlines.restore(deadlines)

    def _run_release(self, release_s: float, start_s: float) -> None:
        started = self.clock.now()
        wall = self.stopwatch()
        lateness = started - release_s
        k = self.release_index
        if lateness >= self.period_s:
            due = max(math.floor((started - start_s) / self.period_s), k + 1)
            self.deadlines.record_late_wakeup(due - k)
            k = self.release_index = due
            release_s = start_s + k * self.period_s
        self._guarded("inputs", self.inputs.before_step, release_s)
        for task in self.tasks:
            if k % task.period_steps == 0:
                try:
                    task.on_step(release_s)
                except Exception as exc:  # the loop must outlive any fault in one task
                    self._fault(type(task).__name__, exc, release_s)
        self.deadlines.record(lateness, self.stopwatch() - wall)
        finished = self.clock.now()
        next_release = release_s + self.period_s
        if finished > next_release:
            aligned = math.floor((finished - start_s) / self.period_s) + 1
            self.deadlines.record_overrun(aligned - (k + 1))
            self.release_index = aligned
        else:
            self.release_index = k + 1

    def _guarded(self, name: str, call: Callable[[float], None], now_s: float) -> None:
        try:
            call(now_s)
        except Exception as exc:  # the loop must outlive any fault in one task
            self._fault(name, exc, now_s)

    def _fault(self, name: str, exc: Exception, now_s: float) -> None:
        self.faults.count += 1
        self.faults.by_task[name] = self.faults.by_task.get(name, 0) + 1
        self.faults.last = f"{name}: {type(exc).__name__}: {exc}"
        if self.faults.by_task[name] <= 3:
            log.error("task %s failed at t=%.3f s; continuing", name, now_s, exc_info=exc)
