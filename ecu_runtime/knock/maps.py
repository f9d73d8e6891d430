"""Run-time lookup of calibration maps: a number or a speed × load table, and reference points."""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Sequence

import numpy as np

from ecu_runtime.knock.settings import SpeedLoadTable

__all__ = ["ReferenceWeights", "SpeedLoadLookup", "axis_scale"]

_SAME_POINT = 1e-12
"""Scaled squared distance below which the operating point is taken as the reference point itself."""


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
        self._table = None if isinstance(value, float) else value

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


class ReferenceWeights:
    """Inverse-squared-distance (Shepard) weights of reference operating points at a query point.

    Distances are taken after dividing each axis by its scale; at a reference point (within
    rounding) that point alone has weight 1, so a map reproduces its fitted points exactly. The
    fitted points need not form a grid (pilot injections were only tested at one main timing).
    The last query is remembered: the commanded point changes rarely, a cycle's lookup is then free.
    """

    def __init__(self, coordinates: Sequence[Sequence[float]], scales: Sequence[float]) -> None:
        self._scales = np.asarray(scales, dtype=float)
        self._coords = np.asarray(coordinates, dtype=float) / self._scales
        if self._coords.ndim != 2 or self._coords.shape[1] != self._scales.size:
            raise ValueError(
                f"need one coordinate per scale, got {self._coords.shape} for {self._scales.size}"
            )
        self._last: tuple[tuple[float, ...], np.ndarray] | None = None

    def __call__(self, point: tuple[float, ...]) -> np.ndarray:
        """Weights of the reference points at ``point`` (same axis order as the coordinates); sum 1."""
        last = self._last
        if last is not None and last[0] == point:
            return last[1]
        distance2 = ((self._coords - np.asarray(point) / self._scales) ** 2).sum(axis=1)
        nearest = int(np.argmin(distance2))
        if distance2[nearest] < _SAME_POINT:
            weights = np.zeros_like(distance2)
            weights[nearest] = 1.0
        else:
            weights = 1.0 / distance2
            weights /= weights.sum()
        weights.setflags(write=False)
        self._last = (point, weights)
        return weights


def axis_scale(values: Iterable[float]) -> float:
    """Smallest gap between distinct fitted values on an axis, so neighbours are one unit apart
    (1 for an axis with one value): the distance scale a fit gives :class:`ReferenceWeights`."""
    distinct = np.unique(np.asarray(list(values), dtype=float))
    return float(np.diff(distinct).min()) if distinct.size > 1 else 1.0
