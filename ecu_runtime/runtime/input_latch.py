"""Sensor inputs latched at the release instants of a grid on the bus's own clock.

SocketCAN stamps every received frame with the kernel's CLOCK_REALTIME; the executive waits on
CLOCK_MONOTONIC. With the releases placed on the period grid of the bus clock (`BusClockGrid`)
and each step taking exactly the sensor frames stamped at or before its release (`InputLatch`),
what a live step used is a function of the bus log alone: a replay of a `candump -l` gives each
release the live one's inputs however late the live ECU woke or however long its step took
(a frame that arrives while a step runs waits for the next release, live and in replay). It is
what AUTOSAR schedule tables synchronised to the global time do, for the same reason.

The kernel stamps a frame when the interface queues it; the receive softirq hands it to the
sockets later, by microseconds on an idle box and by a millisecond or more on a loaded or
emulated CPU (seen in the qemu guest). A step woken right at its grid point could therefore miss a
frame stamped just before it, which the replay would give it. So the releases come a guard after
their grid points (`DEFAULT_GUARD_S`), each still taking what is stamped up to its grid point; a
frame that arrives after the step it belongs to has drained all the same is used by the next one,
and counted (`InputLatch.late_frames`), so that a replay's disagreement can be told from a fault.

Stamps are compared in whole microseconds, truncated (`bus_microsecond`): what `candump -l` shows
of the kernel's stamp and `ecu-runtime record` writes, so a log of either tells which release took
a frame stamped within a microsecond of a grid point (python-can's float stamp keeps 0.24 µs at
this epoch; a candump log can disagree with it only where the float rounded across a µs edge).

The two clocks advance at the same rate (NTP slews both); their offset changes only if the wall
clock is stepped, after which a replay can no longer tell the live releases from the log.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: `ecu-runtime run --help` reads DEFAULT_GUARD_S without python-can
    import can

    from ecu_runtime.can.bus import FrameSink

RESOLUTION_NS = 1_000
"""Logs keep microseconds: grid, guard and stamps are compared in whole ones."""
US_PER_S = 1_000_000
NUDGE_US = 1e-3
"""A stamp within a nanosecond below a whole microsecond is that microsecond (simulated time, or a
decimal read back, lands on the float just below it)."""
OFFSET_SAMPLES = 5
DEFAULT_GUARD_S = 0.002
"""How long after its grid point a live release runs: far above the kernel's hand-over on an idle
box, and above the 0.6 ms one frame took in the qemu guest under host load (a starved guest handed
over 4 frames in a minute later still, up to 20 ms: counted late, not prevented)."""


def bus_microsecond(stamp_s: float) -> int:
    """The microsecond `stamp_s` lies in: truncated, as candump shows the kernel's stamp. Computed
    from the float exactly (whole seconds apart, so the fraction keeps all its bits)."""
    whole = math.floor(stamp_s)
    return whole * US_PER_S + math.floor((stamp_s - whole) * US_PER_S + NUDGE_US)


def microsecond_stamp(stamp_s: float) -> float:
    """`stamp_s` truncated to its microsecond, as candump writes it: how recordings keep stamps."""
    return bus_microsecond(stamp_s) / US_PER_S


def check_guard(period_s: float, guard_s: float) -> None:
    """ValueError unless 0 <= guard < half the period (a release must stay nearer its own grid point)."""
    if not 0.0 <= guard_s < period_s / 2:
        raise ValueError(
            f"input guard {guard_s * 1e3:g} ms: needs 0 <= guard < half the {period_s * 1e3:g} ms period"
        )


@dataclass(frozen=True)
class BusClockGrid:
    period_ns: int
    offset_ns: int
    """Bus clock minus the executive's clock."""
    guard_ns: int = 0
    """Releases run this long after their grid points (see the module's docstring)."""

    def __post_init__(self) -> None:
        if self.period_ns <= 0 or self.period_ns % RESOLUTION_NS or self.guard_ns % RESOLUTION_NS:
            raise ValueError(
                f"grid period {self.period_ns} ns, guard {self.guard_ns} ns: need whole microseconds"
            )

    @classmethod
    def of_system_clock(cls, period_s: float, guard_s: float = DEFAULT_GUARD_S) -> BusClockGrid:
        """The grid for SocketCAN's timestamps (CLOCK_REALTIME) against time.monotonic, the
        offset read where the two readings bracket each other most tightly."""
        samples = []
        for _ in range(OFFSET_SAMPLES):
            before, wall, after = time.monotonic_ns(), time.time_ns(), time.monotonic_ns()
            samples.append((after - before, wall - (before + after) // 2))
        return cls.of_period(period_s, min(samples)[1], guard_s)

    @classmethod
    def of_period(cls, period_s: float, offset_ns: int = 0, guard_s: float = 0.0) -> BusClockGrid:
        """The grid of `period_s`; offset 0 where the frames carry the executive's own time
        (simulated time, a log replayed in it)."""
        check_guard(period_s, guard_s)
        return cls(round(period_s * 1e9), offset_ns, round(guard_s * 1e9))

    def first_release(self, now_s: float) -> float:
        """Executive time of the first release (a grid point plus the guard) at or after `now_s`."""
        bus_ns = round(now_s * 1e9) + self.offset_ns - self.guard_ns
        grid_ns = -(-bus_ns // self.period_ns) * self.period_ns
        return (grid_ns + self.guard_ns - self.offset_ns) / 1e9

    def point(self, now_s: float) -> int:
        """Index on the bus clock of the last grid point a guard or more before executive time
        `now_s`, the one the release there takes its inputs up to (a step woken at its release may
        read a clock a hair below it, hence the resolution's slack)."""
        return int(self.points(np.array([now_s]))[0])

    def points(self, times_s: np.ndarray) -> np.ndarray:
        """`point` of each of an array of times (int64), the one formula for the live latch and
        the replay's dating of its releases (the times' nanoseconds rounded half to even)."""
        ns = np.round(np.asarray(times_s, dtype=np.float64) * 1e9).astype(np.int64)
        return (ns + self.offset_ns - self.guard_ns + RESOLUTION_NS) // self.period_ns

    def cut_us(self, now_s: float) -> int:
        """Bus microsecond of that grid point."""
        return self.point(now_s) * (self.period_ns // RESOLUTION_NS)


class InputLatch:
    """In front of the RX dispatcher: frames stamped after the current release wait for the
    release they belong to. Only frames stamped within two periods after it are held; a stamp
    further out is not on the grid's clock, nor is one that is not a finite number, and such a
    frame is passed on at once (it never waits forever for a release that will not come). Each
    frame is held or passed by its own stamp alone, never kept behind one held for a later
    release: a frame stamped ahead, be it a corrupted one the monitors will drop, delays no other.
    A frame stamped up to a grid point whose step has already drained is late: passed on to the
    next step, and counted with its age on arrival."""

    def __init__(self, sink: FrameSink, grid: BusClockGrid, now: Callable[[], float]) -> None:
        self.sink = sink
        self.grid = grid
        self.now = now
        self._cut_us = -(1 << 62)
        self._taken_us = -(1 << 62)
        """Frames stamped up to here belonged to a step that has drained."""
        self._hold_span_us = 2 * grid.period_ns // RESOLUTION_NS
        self._held: deque[tuple[int, can.Message]] = deque()
        self.late_frames = 0
        self.late_age_max_s = 0.0
        self.first_late_stamp_s: float | None = None
        """Bus time of the first late frame: a replay can follow the live steps up to there."""

    @property
    def held(self) -> int:
        return len(self._held)

    def on_message(self, msg: can.Message, t_s: float) -> None:
        if not math.isfinite(msg.timestamp):
            self.sink.on_message(msg, t_s)
            return
        stamp_us = bus_microsecond(msg.timestamp)
        if self._cut_us < stamp_us <= self._cut_us + self._hold_span_us:
            self._held.append((stamp_us, msg))
            return
        if self._taken_us - self._hold_span_us < stamp_us <= self._taken_us:
            self.late_frames += 1
            if self.first_late_stamp_s is None:
                self.first_late_stamp_s = msg.timestamp
            age = self.now() + self.grid.offset_ns / 1e9 - msg.timestamp
            self.late_age_max_s = max(self.late_age_max_s, age)
        self.sink.on_message(msg, t_s)

    def release(self, now_s: float) -> None:
        """At a step, before its drain: pass on the held frames its release takes, in the order
        they came; keep the rest."""
        self._taken_us = self._cut_us
        self._cut_us = cut = self.grid.cut_us(now_s)
        if not self._held:
            return
        kept: deque[tuple[int, can.Message]] = deque()
        on_message, beyond = self.sink.on_message, cut + self._hold_span_us
        for entry in self._held:
            if cut < entry[0] <= beyond:
                kept.append(entry)
            else:
                on_message(entry[1], now_s)
        self._held = kept

    def drained(self) -> None:
        """After the step's drain: what is stamped up to its grid point and comes now is late."""
        self._taken_us = self._cut_us
