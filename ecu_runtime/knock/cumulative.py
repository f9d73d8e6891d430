"""MFB75 from the shape of the whole KnockIntCA trace, mapped per commanded operating point.

Why not only the rule (4.7)-(4.9): on this engine the knock energy peaks at the premixed burn,
4-8° before MFB75, and with a pilot KnockIntCA seldom stays above a threshold for three degrees,
so the rule finds nothing in a third of the cycles and its offset depends on the injection
(docs/knock.md). The cumulative KnockIntCA over the window always exists; the crank angles θ_k
where it reaches fixed shares q_k of its total follow the combustion as a whole, with a lag that
depends on how the fuel burns (premixed against diffusion), i.e. on the operating point the ECU
commands. So per reference operating point a linear estimator is fitted on calibration runs:

    MFB75 = c0 + Σ_k c_k · θ_k + c_E · ln E,      E = Σ KnockIntCA over the window

The ln E term carries the paper's observation that strong knock pulls the estimate early
(Table 4-2). Between reference points the estimates are blended by inverse squared distance
(:class:`~ecu_runtime.knock.maps.ReferenceWeights`); a blend of linear estimators is the linear
estimator with the blended coefficients, so one dot product per cycle.

Within a degree the cumulative sum is taken as linear (KnockIntCA(i) spread evenly over
[i, i+1)): that is all the trace says about where inside the degree the energy lies.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ecu_runtime.knock.maps import ReferenceWeights, axis_scale
from ecu_runtime.knock.settings import CumulativeMapSettings, CumulativePoint

__all__ = [
    "MIN_INTEGRAL_SHARE",
    "CumulativeMap",
    "CumulativeSample",
    "crossing_angles",
    "fit_cumulative_map",
    "regressors",
]

MIN_INTEGRAL_SHARE = 0.5
"""The fitted min_window_integral is this share of the quietest fired calibration cycle's window
total: every fired cycle of the calibration runs passes with a factor 2 in hand, while a window with
no combustion (injector knocks and noise only, ≈ 0.01-0.05 per degree here) stays below."""


def crossing_angles(knock_int_ca: np.ndarray, first_deg: int, fractions: np.ndarray) -> np.ndarray | None:
    """Crank angles where Σ KnockIntCA from ``first_deg`` reaches each of ``fractions`` × the total.

    ``knock_int_ca[k]`` is KnockIntCA(first_deg + k) (all >= 0); ``fractions`` lie in (0, 1).
    None if the total is not > 0 (nothing to locate). A level reached inside degree i gives
    i + (level - Σ before i) / KnockIntCA(i), in [i, i + 1].
    """
    cumulative = np.cumsum(knock_int_ca)
    total = float(cumulative[-1]) if cumulative.size else 0.0
    if not total > 0:
        return None
    levels = fractions * total
    # First degree whose end reaches the level; its KnockIntCA is > 0 because the level is not
    # reached before it.
    degree = np.searchsorted(cumulative, levels, side="left")
    ca = knock_int_ca[degree]
    before = cumulative[degree] - ca
    return first_deg + degree + (levels - before) / ca


def regressors(
    knock_int_ca: np.ndarray, first_deg: int, fractions: np.ndarray, min_window_integral: float
) -> np.ndarray | None:
    """The estimator's inputs [1, θ_1 .. θ_K, ln E] of one cycle, or None below ``min_window_integral``."""
    total = float(knock_int_ca.sum())
    if not total >= min_window_integral:  # also False for NaN
        return None
    angles = crossing_angles(knock_int_ca, first_deg, fractions)
    if angles is None:
        return None
    out = np.empty(angles.size + 2)
    out[0] = 1.0
    out[1:-1] = angles
    out[-1] = math.log(total)
    return out


def _coefficients(point: CumulativePoint) -> list[float]:
    return [point.intercept_deg, *point.crossing_gains, point.log_integral_gain_deg]


class CumulativeMap:
    """The calibrated estimator: MFB75 of one cycle's KnockIntCA at the commanded operating point."""

    def __init__(self, settings: CumulativeMapSettings, first_deg: int, end_deg: int) -> None:
        self._fractions = np.asarray(settings.fractions, dtype=float)
        self._min_integral = settings.min_window_integral
        self._first_deg = first_deg
        self._end_deg = end_deg
        self._weights = ReferenceWeights(
            [
                (p.speed_rpm, p.load_imep_bar, p.main_timing_deg_btdc, p.pilot_pulse_ms)
                for p in settings.points
            ],
            (
                settings.speed_scale_rpm,
                settings.load_scale_bar,
                settings.main_timing_scale_deg,
                settings.pilot_pulse_scale_ms,
            ),
        )
        self._coefficients = np.array([_coefficients(p) for p in settings.points])

    def coefficients(
        self, speed_rpm: float, load_imep_bar: float, main_timing_deg_btdc: float, pilot_pulse_ms: float
    ) -> np.ndarray:
        """[c0, c_1 .. c_K, c_E] at an operating point: the reference points' coefficients blended."""
        return (
            self._weights((speed_rpm, load_imep_bar, main_timing_deg_btdc, pilot_pulse_ms))
            @ self._coefficients
        )

    def mfb75(
        self,
        knock_int_ca: np.ndarray,
        speed_rpm: float,
        load_imep_bar: float,
        main_timing_deg_btdc: float,
        pilot_pulse_ms: float,
    ) -> float | None:
        """MFB75 in crank degrees after TDC, or None: window too quiet, an input not finite, or an
        estimate outside the analysed window (which the trace cannot support)."""
        point = (speed_rpm, load_imep_bar, main_timing_deg_btdc, pilot_pulse_ms)
        if not all(math.isfinite(v) for v in point):
            return None
        inputs = regressors(knock_int_ca, self._first_deg, self._fractions, self._min_integral)
        if inputs is None:
            return None
        value = float(self.coefficients(*point) @ inputs)
        return value if self._first_deg <= value <= self._end_deg else None


@dataclass(frozen=True, slots=True)
class CumulativeSample:
    """One fired calibration cycle: its commanded operating point, KnockIntCA and true MFB75."""

    speed_rpm: float
    load_imep_bar: float
    main_timing_deg_btdc: float
    pilot_pulse_ms: float
    knock_int_ca: np.ndarray
    mfb75_true_deg: float


def fit_cumulative_map(
    samples: Iterable[CumulativeSample], first_deg: int, fractions: tuple[float, ...]
) -> CumulativeMapSettings:
    """Least squares of the true MFB75 on [1, θ_1 .. θ_K, ln E] per operating point.

    ``min_window_integral`` is MIN_INTEGRAL_SHARE of the smallest window total among the samples;
    axis scales as the blend map's (smallest gap between fitted values). Every operating point needs
    more cycles than coefficients, and crossings that vary independently; raises ValueError naming
    the point otherwise.
    """
    groups: dict[tuple[float, float, float, float], list[CumulativeSample]] = defaultdict(list)
    for sample in samples:
        key = (
            float(sample.speed_rpm),
            float(sample.load_imep_bar),
            float(sample.main_timing_deg_btdc),
            float(sample.pilot_pulse_ms),
        )
        groups[key].append(sample)
    if not groups:
        raise ValueError("no samples to fit the cumulative map from")
    totals = [float(s.knock_int_ca.sum()) for group in groups.values() for s in group]
    if not min(totals) > 0:
        raise ValueError("a sample has no knock signal in its window (window total 0)")
    min_integral = MIN_INTEGRAL_SHARE * min(totals)
    levels = np.asarray(fractions, dtype=float)
    points = []
    for key, group in sorted(groups.items()):
        rows = [regressors(s.knock_int_ca, first_deg, levels, min_integral) for s in group]
        assert all(r is not None for r in rows)  # min_integral is below every sample's total
        x = np.array(rows, dtype=float)
        y = np.array([s.mfb75_true_deg for s in group])
        if len(group) <= x.shape[1]:
            raise ValueError(f"operating point {key!r}: {len(group)} cycles for {x.shape[1]} coefficients")
        solution, _, rank, _ = np.linalg.lstsq(x, y, rcond=None)
        if rank < x.shape[1]:
            raise ValueError(f"operating point {key!r}: the crossing angles do not vary independently")
        points.append(
            CumulativePoint(
                speed_rpm=key[0],
                load_imep_bar=key[1],
                main_timing_deg_btdc=key[2],
                pilot_pulse_ms=key[3],
                intercept_deg=float(solution[0]),
                crossing_gains=tuple(float(v) for v in solution[1:-1]),
                log_integral_gain_deg=float(solution[-1]),
            )
        )
    return CumulativeMapSettings(
        fractions=tuple(float(f) for f in fractions),
        min_window_integral=min_integral,
        speed_scale_rpm=axis_scale(k[0] for k in groups),
        load_scale_bar=axis_scale(k[1] for k in groups),
        main_timing_scale_deg=axis_scale(k[2] for k in groups),
        pilot_pulse_scale_ms=axis_scale(k[3] for k in groups),
        points=tuple(points),
    )
