"""Speed and load over time: linear between a scenario's profile points, constant after the last."""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence

from hil_sim.scenario import ProfilePoint

__all__ = ["OperatingProfile"]


class OperatingProfile:
    """Piecewise-linear (speed, load) with the end of each constant stretch known in advance,
    so the engine recomputes its speed-dependent coefficients only while a ramp is running."""

    def __init__(self, points: Sequence[ProfilePoint]) -> None:
        self._times = [point.t_s for point in points]
        self._points = list(points)

    def at(self, t_s: float) -> tuple[float, float]:
        """(speed_rpm, load) at ``t_s``."""
        index = bisect_right(self._times, t_s) - 1
        here = self._points[index]
        if index + 1 == len(self._points):
            return here.speed_rpm, here.load
        after = self._points[index + 1]
        w = (t_s - here.t_s) / (after.t_s - here.t_s)
        return here.speed_rpm + w * (after.speed_rpm - here.speed_rpm), here.load + w * (
            after.load - here.load
        )

    def steady_until(self, t_s: float) -> float:
        """Time up to which the operating point stays what it is at ``t_s`` (``t_s`` in a ramp)."""
        index = bisect_right(self._times, t_s) - 1
        if index + 1 == len(self._points):
            return math.inf
        here, after = self._points[index], self._points[index + 1]
        if (here.speed_rpm, here.load) == (after.speed_rpm, after.load):
            return after.t_s
        return t_s

    @property
    def min_speed_rpm(self) -> float:
        return min(point.speed_rpm for point in self._points)
