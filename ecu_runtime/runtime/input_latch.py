"""Sensor inputs latched at the release instants of a grid on the bus's own clock.

SocketCAN stamps every received frame with the kernel's CLOCK_REALTIME; the executive waits on
CLOCK_MONOTONIC. With the releases placed on the period grid of the bus clock (`BusClockGrid`)
and each step taking exactly the sensor frames stamped at or before its release (`InputLatch`),
what a live step used is a function of the bus log alone: a replay of a `candump -l` gives each
release the live one's inputs however late the live ECU woke or however long its step took
(a frame that arrives while a step runs waits for the next release, live and in replay). It is
what AUTOSAR schedule tables synchronised to the global time do, for the same reason.

The two clocks advance at the same rate (NTP slews both); their offset changes only if the wall
clock is stepped, after which a replay can no longer tell the live releases from the log.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import can

from ecu_runtime.can.bus import FrameSink

RESOLUTION_NS = 1_000
"""Logs keep microseconds: a frame stamped within one of a release counts as at the release."""
SLACK_S = RESOLUTION_NS / 1e9
OFFSET_SAMPLES = 5


@dataclass(frozen=True)
class BusClockGrid:
    period_ns: int
    offset_ns: int
    """Bus clock minus the executive's clock."""

    @classmethod
    def of_system_clock(cls, period_s: float) -> BusClockGrid:
        """The grid for SocketCAN's timestamps (CLOCK_REALTIME) against time.monotonic, the
        offset read where the two readings bracket each other most tightly."""
        samples = []
        for _ in range(OFFSET_SAMPLES):
            before, wall, after = time.monotonic_ns(), time.time_ns(), time.monotonic_ns()
            samples.append((after - before, wall - (before + after) // 2))
        return cls.of_period(period_s, min(samples)[1])

    @classmethod
    def of_period(cls, period_s: float, offset_ns: int = 0) -> BusClockGrid:
        """The grid of `period_s`; offset 0 where the frames carry the executive's own time
        (simulated time, a log replayed in it)."""
        return cls(round(period_s * 1e9), offset_ns)

    def first_release(self, now_s: float) -> float:
        """Executive time of the first grid point at or after `now_s`."""
        bus_ns = round(now_s * 1e9) + self.offset_ns
        grid_ns = -(-bus_ns // self.period_ns) * self.period_ns
        return (grid_ns - self.offset_ns) / 1e9

    def point(self, now_s: float) -> int:
        """Index on the bus clock of the last grid point at or before executive time `now_s` (a
        step woken at its release may read a clock a hair below it, hence the resolution's slack)."""
        return (round(now_s * 1e9) + self.offset_ns + RESOLUTION_NS) // self.period_ns

    def cut_s(self, now_s: float) -> float:
        """Bus time of that grid point."""
        return self.point(now_s) * self.period_ns / 1e9


class InputLatch:
    """In front of the RX dispatcher: frames stamped after the current release wait for the
    release they belong to. Only frames stamped within two periods after it are held; a stamp
    further out is not on the grid's clock, and such a frame is passed on at once (it never waits
    forever for a release that will not come)."""

    def __init__(self, sink: FrameSink, grid: BusClockGrid) -> None:
        self.sink = sink
        self.grid = grid
        self._cut_s = -float("inf")
        self._hold_span_s = 2 * grid.period_ns / 1e9
        self._held: deque[can.Message] = deque()

    @property
    def held(self) -> int:
        return len(self._held)

    def on_message(self, msg: can.Message, t_s: float) -> None:
        if self._held or self._cut_s + SLACK_S < msg.timestamp <= self._cut_s + self._hold_span_s:
            self._held.append(msg)
        else:
            self.sink.on_message(msg, t_s)

    def release(self, now_s: float) -> None:
        """At a step, before its drain: pass on the held frames its release takes."""
        self._cut_s = cut = self.grid.cut_s(now_s)
        held, on_message = self._held, self.sink.on_message
        limit = cut + SLACK_S
        while held and (held[0].timestamp <= limit or held[0].timestamp > cut + self._hold_span_s):
            on_message(held.popleft(), now_s)
