"""Injectable clocks: the executive runs the same code in real time and in simulated time.

`RealTimeClock` waits for absolute deadlines on the monotonic clock: it sleeps until shortly
before the release and spins the rest, because `time.sleep` overshoots by the scheduler's
granularity. `SimulatedClock` never sleeps: waiting for a release advances simulated time and
lets a co-simulation (the virtual engine) run up to it, so a run is as fast as the machine allows
and gives the same numbers every time.

A wait may be given an `idle` hook, `idle(timeout_s)`: block for at most `timeout_s` on input and
handle what arrives. The real-time clock spends its sleep in it, so frames are taken (and event
tasks such as the knock task answer) as they arrive instead of at the next release; the
simulated clock ignores it, because in lockstep nothing arrives between releases that the drain
at the release does not see.

Compiled (mypyc), both stay open to subclasses in interpreted code (a test's late-waking clock).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

from mypy_extensions import mypyc_attr

Idle = Callable[[float], None]


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on this clock's monotonic time base."""
        ...

    def wait_until(self, t_s: float, idle: Idle | None = None) -> None:
        """Return at (not before) time `t_s`; immediately if it has passed."""
        ...


@mypyc_attr(allow_interpreted_subclasses=True)
class RealTimeClock:
    """Monotonic wall time with absolute-deadline waits: sleep, then a short spin."""

    def __init__(self, spin_s: float = 0.0005) -> None:
        self.spin_s = spin_s

    def now(self) -> float:
        return time.monotonic()

    def wait_until(self, t_s: float, idle: Idle | None = None) -> None:
        while (remaining := t_s - time.monotonic() - self.spin_s) > 0:
            if idle is None:
                time.sleep(remaining)
            else:
                idle(remaining)
        while time.monotonic() < t_s:
            pass


@mypyc_attr(allow_interpreted_subclasses=True)
class SimulatedClock:
    """Simulated time that moves only when waited on; `on_advance(t)` runs the co-simulation to t."""

    def __init__(self, start_s: float = 0.0, on_advance: Callable[[float], None] | None = None) -> None:
        self._now = start_s
        self.on_advance = on_advance

    def now(self) -> float:
        return self._now

    def wait_until(self, t_s: float, idle: Idle | None = None) -> None:
        if t_s <= self._now:
            return
        if self.on_advance is not None:
            self.on_advance(t_s)
        self._now = t_s

    def elapse_to(self, t_s: float) -> None:
        """Let time pass to `t_s` within a step (no co-simulation runs): a step that takes that
        long, as a stalled live ECU's did. Past a release, the executive skips it as an overrun."""
        self._now = max(self._now, t_s)

    def state(self) -> float:
        """The time now, for `restore` (a replay's checkpoint, `replay.following`)."""
        return self._now

    def restore(self, now_s: float) -> None:
        """Back to a time `state` gave; nothing runs (the co-simulation's own state is its own)."""
        self._now = now_s
