"""Run-time lookup of a calibration value that is a number or a speed × load table."""

from __future__ import annotations

import bisect

from ecu_runtime.calibration.knock_section import SpeedLoadTable

__all__ = ["SpeedLoadLookup"]


def _bracket(breakpoints: tuple[float, ...], x: float) -> tuple[int, int, float]:
    """Indices of the two breakpoints around ``x`` and the weight of the upper one, clamped at the ends."""
    if x <= breakpoints[0] or len(breakpoints) == 1:
        return 0, 0, 0.0
    if x >= breakpoints[-1]:
        last = len(breakpoints) - 1
        return last, last, 0.0
    upper = bisect.bisect_right(breakpoints, x)
    lower = upper - 1
    return lower, upper, (x - breakpoints[lower]) / (breakpoints[upper] - breakpoints[lower])


class SpeedLoadLookup:
    """Bilinear interpolation in a :class:`SpeedLoadTable`, constant beyond its edges (ECU-map style).

    A plain number gives a constant. Pure Python on tuples: a table lookup is a few µs, less than
    the numpy call overhead for a 2-D interpolation of one point.
    """

    def __init__(self, value: float | SpeedLoadTable) -> None:
        self._constant = value if isinstance(value, float) else None
        self._table = value if isinstance(value, SpeedLoadTable) else None

    def __call__(self, speed_rpm: float, load_imep_bar: float) -> float:
        if self._constant is not None:
            return self._constant
        table = self._table
        assert table is not None
        i0, i1, ws = _bracket(table.speed_rpm, speed_rpm)
        j0, j1, wl = _bracket(table.load_imep_bar, load_imep_bar)
        rows = table.values
        low = rows[i0][j0] + wl * (rows[i0][j1] - rows[i0][j0])
        high = rows[i1][j0] + wl * (rows[i1][j1] - rows[i1][j0])
        return low + ws * (high - low)
