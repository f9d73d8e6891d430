"""Fault windows of a scenario as a timeline of active-fault sets, looked up by tick."""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence

from hil_sim.scenario import Fault

__all__ = ["FaultTimeline"]

NEVER = 1 << 62


class FaultTimeline:
    """Which fault kinds are active at a tick; each window is [start_s, end_s).

    ``advance`` is for the engine's forward-only clock: it tells when to look again, so the
    10 ms housekeeping costs one comparison between fault boundaries.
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

    def active(self, tick: int) -> frozenset[str]:
        """The kinds active at ``tick``."""
        index = bisect_right(self._boundaries, tick) - 1
        return self._sets[index] if index >= 0 else frozenset()

    def advance(self, tick: int) -> frozenset[str]:
        """``active(tick)``, and ``next_change_tick`` moved past ``tick`` (ticks only go forward)."""
        index = bisect_right(self._boundaries, tick)
        self.next_change_tick = self._boundaries[index] if index < len(self._boundaries) else NEVER
        return self.active(tick)
