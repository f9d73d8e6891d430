"""Bus failures as two events: `bus_error` when sends or receives start failing, `bus_recovered` after.

`can.bus.send`/`drain` count a failing interface (python-can's CanOperationError when `ip link set
can0 down`, a full TX queue at bus-off) instead of raising, and the loop keeps its rhythm. This step
task watches those counters, so an outage shows up in the log once when it starts and once when it
ends, with its length and error counts, rather than as one line per failed frame.
"""

from __future__ import annotations

import logging

import can

from ecu_runtime.can.bus import BusCounters, bus_counters
from ecu_runtime.service.logs import log_event

RECOVERY_STEPS = 4
"""Error-free steps (100 ms at 25 ms, one ECU_STATUS period) before the bus counts as back."""


class BusHealthTask:
    period_steps = 1

    def __init__(self, bus: can.BusABC, recovery_steps: int = RECOVERY_STEPS) -> None:
        self.bus = bus
        self.recovery_steps = recovery_steps
        self.outages = 0
        self.degraded = False
        self._last = (0, 0)
        self._at_outage_start = (0, 0)
        self._outage_start_s = 0.0
        self._clean_steps = 0

    @property
    def counters(self) -> BusCounters:
        return bus_counters(self.bus)

    def on_step(self, now_s: float) -> None:
        c = self.counters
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
                    "CAN interface failing; the loop goes on, inputs time out to LIMP",
                    logging.WARNING,
                    send_errors=c.send_errors,
                    receive_errors=c.receive_errors,
                )
        elif self.degraded:
            self._clean_steps += 1
            if self._clean_steps >= self.recovery_steps:
                self.degraded = False
                log_event(
                    "bus_recovered",
                    outage_s=round(now_s - self._outage_start_s, 3),
                    send_errors=current[0] - self._at_outage_start[0],
                    receive_errors=current[1] - self._at_outage_start[1],
                )
        self._last = current
