"""Fault windows of a scenario and what each fault kind does to the frames the engine sends.

Faults act on frames only, never on the physics: a sensor goes silent, reports a fault state or an
implausible value, or its frame fails E2E. The node looks the active set up at each send tick.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from typing import NamedTuple

from hil_sim.model.sensors import SNA
from hil_sim.model.ticks import NEVER
from hil_sim.scenario import Fault, FaultKind

__all__ = ["FRAME_FAULTS", "OUT_OF_RANGE_LAMBDA", "SENSOR_FAULT", "FaultTimeline", "FrameFault"]

SENSOR_FAULT = 2  # LAMBDA.SensorState FAULT
OUT_OF_RANGE_LAMBDA = 5.5  # raw-valid, above the DBC's plausible 0.6..5


class FrameFault(NamedTuple):
    """The effect of one fault kind on the frames of one message."""

    message: str
    silent: bool = False  # the frame is not sent
    signal: str | None = None  # this signal carries `value` instead of its reading ...
    value: float | int | str = SNA  # ... unless the reading is SNA; an SNA value skips the reading
    bad_checksum: bool = False
    freeze_counter: bool = False


FRAME_FAULTS: dict[FaultKind, FrameFault] = {
    "lambda_fault": FrameFault("LAMBDA", signal="SensorState", value=SENSOR_FAULT),
    "lambda_silent": FrameFault("LAMBDA", silent=True),
    "maf_silent": FrameFault("MAF", silent=True),
    "speed_silent": FrameFault("ENGINE_SPEED", silent=True),
    "lambda_bad_checksum": FrameFault("LAMBDA", bad_checksum=True),
    "lambda_frozen_counter": FrameFault("LAMBDA", freeze_counter=True),
    "lambda_out_of_range": FrameFault("LAMBDA", signal="Lambda", value=OUT_OF_RANGE_LAMBDA),
    "maf_sna": FrameFault("MAF", signal="AirMassFlow", value=SNA),
}


class FaultTimeline:
    """Which fault kinds are active at a tick; each window is [start_s, end_s).

    ``advance`` is for the engine's forward-only clock: it tells when to look again, so a send
    tick costs one comparison between fault boundaries.
    """

    def __init__(self, faults: Sequence[Fault], ticks_per_s: int) -> None:
        windows = [
            (math.ceil(f.start_s * ticks_per_s - 1e-6), math.ceil(f.end_s * ticks_per_s - 1e-6), f.kind)
            for f in faults
        ]
        self._boundaries = sorted({tick for start, end, _ in windows for tick in (start, end)})
        self._sets = [
            frozenset(kind for start, end, kind in windows if start <= boundary < end)
            for boundary in self._boundaries
        ]

        self.next_change_tick = self._boundaries[0] if self._boundaries else NEVER

    def active(self, tick: int) -> frozenset[FaultKind]:
        """The kinds active at ``tick``."""
        index = bisect_right(self._boundaries, tick) - 1
        return self._sets[index] if index >= 0 else frozenset()

    def advance(self, tick: int) -> frozenset[FaultKind]:
        """``active(tick)``, and ``next_change_tick`` moved past ``tick`` (ticks only go forward)."""
        index = bisect_right(self._boundaries, tick)
        self.next_change_tick = self._boundaries[index] if index < len(self._boundaries) else NEVER
        return self.active(tick)
