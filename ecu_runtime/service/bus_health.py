"""What goes wrong on the service's bus, as a few log events rather than one line per frame.

`can.bus.send`/`receive` count a failing interface (python-can's CanOperationError when `ip link
set can0 down`, ENOBUFS from a full TX queue) instead of raising, and the loop keeps its rhythm.
This step task watches those counters and the bus:

* `bus_error` when sends or receives start failing, `bus_recovered` (its length and error
  counts) after `RECOVERY_STEPS` clean steps;
* `bus_lost` when the interface is gone (deleted, unplugged), then an attempt to open it again
  every `REOPEN_STEPS` steps, and `bus_reopened` when one succeeds (`reopening_bus`);
* `bus_error_frames` when the controller reports bus errors, at most once a second while they
  go on, with their classes.

The end of a condition is logged at the level of its start (warning), so a log filtered to
warnings shows when each one ended too.
"""

from __future__ import annotations

import logging
import math

from ecu_runtime.can.bus import BusCounters, bus_counters
from ecu_runtime.service.logs import log_event
from ecu_runtime.service.reopening_bus import ReopeningBus

RECOVERY_STEPS = 4
"""Error-free steps (100 ms at 25 ms, one ECU_STATUS period) before the bus counts as back."""
REOPEN_STEPS = 4
"""Steps between two attempts to open a lost interface again (100 ms at 25 ms)."""
ERROR_FRAME_REPORT_S = 1.0
"""Shortest time between two `bus_error_frames` events."""


class BusHealthTask:
    period_steps = 1

    def __init__(self, bus: ReopeningBus, recovery_steps: int = RECOVERY_STEPS) -> None:
        self.bus = bus
        self.recovery_steps = recovery_steps
        self.outages = 0
        self.degraded = False
        self._last = (0, 0)
        self._at_outage_start = (0, 0)
        self._outage_start_s = 0.0
        self._clean_steps = 0
        self._lost_since_s: float | None = None
        self._lost_steps = 0
        self._error_frames_reported = 0
        self._error_frames_report_s = -math.inf

    @property
    def counters(self) -> BusCounters:
        return bus_counters(self.bus)

    def on_step(self, now_s: float) -> None:
        if self.bus.lost:
            self._reopen(now_s)
        c = self.counters
        self._watch_failures(c, now_s)
        if c.error_frames != self._error_frames_reported and (
            now_s - self._error_frames_report_s >= ERROR_FRAME_REPORT_S
        ):
            self._report_error_frames(c, now_s)

    def _reopen(self, now_s: float) -> None:
        if self._lost_since_s is None:
            self._lost_since_s = now_s
            self._lost_steps = 0
            log_event(
                "bus_lost",
                "CAN interface gone (deleted or unplugged); opening it again once it is back",
                logging.WARNING,
                channel=self.bus.config.channel,
                error=self.counters.last_error,
            )
        self._lost_steps += 1
        if self._lost_steps % REOPEN_STEPS == 0 and self.bus.reopen():
            log_event(
                "bus_reopened",
                "CAN interface back: bus opened again with the same filters",
                logging.WARNING,
                channel=self.bus.config.channel,
                lost_s=round(now_s - self._lost_since_s, 3),
                reopens=self.bus.reopens,
            )
            self._lost_since_s = None

    def _watch_failures(self, c: BusCounters, now_s: float) -> None:
        current = (c.send_errors, c.receive_errors)
        if current != self._last:
            self._clean_steps = 0
            if not self.degraded:
                self.degraded = True
                self.outages += 1
                self._outage_start_s = now_s
                self._at_outage_start = self._last
                log_event(
                    "bus_error",
                    "CAN sends or receives failing; the loop goes on, lost inputs time out to LIMP",
                    logging.WARNING,
                    send_errors=c.send_errors,
                    receive_errors=c.receive_errors,
                    error=c.last_error,
                )
        elif self.degraded:
            self._clean_steps += 1
            if self._clean_steps >= self.recovery_steps:
                self.degraded = False
                log_event(
                    "bus_recovered",
                    level=logging.WARNING,
                    outage_s=round(now_s - self._outage_start_s, 3),
                    send_errors=current[0] - self._at_outage_start[0],
                    receive_errors=current[1] - self._at_outage_start[1],
                )
        self._last = current

    def _report_error_frames(self, c: BusCounters, now_s: float) -> None:
        log_event(
            "bus_error_frames",
            "the CAN controller reports bus errors",
            logging.WARNING,
            new=c.error_frames - self._error_frames_reported,
            total=c.error_frames,
            classes=dict(c.error_classes),
        )
        self._error_frames_reported = c.error_frames
        self._error_frames_report_s = now_s
