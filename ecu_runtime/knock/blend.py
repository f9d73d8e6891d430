"""Biodiesel blend from KnockInt and MFB75 together, smoothed over cycles, and the fit of its map.

The paper's future work (Section 4.5): KnockInt alone separates B0 from B50 but hardly B50 from
B100 (Table 4-3), while MFB75 moves earlier with biodiesel content (Fig. 4-8); both also move with
the injection settings, as much as with the blend (Table 4-3: B0's KnockInt is 4.4-18.1 over the
settings). So the map holds, per reference operating point (speed, main timing, pilot pulse), the
mean (KnockInt, MFB75) of each blend class and the cycle-to-cycle spread of each feature.

Per cycle, both features are divided by their spread (so each counts in units of its own noise and
neither dominates) and projected onto the polyline through the class references in that plane; the
position along the polyline is the blend fraction (continuous: a B25 lands between B0 and B50).
Beyond the end classes the projection extrapolates by at most one class step, so the cycle-to-cycle
scatter of a B0 or B100 stays centred on its class when averaged, while one wild cycle moves the
average only boundedly. The class is the one nearest to the smoothed fraction.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ecu_runtime.knock.maps import ReferenceWeights, axis_scale
from ecu_runtime.knock.settings import BlendMapSettings, BlendPoint, BlendSmoothing

__all__ = [
    "BlendMap",
    "BlendSample",
    "BlendSmoother",
    "blend_class_name",
    "fit_blend_map",
    "nearest_class",
]


def blend_class_name(fraction: float) -> str:
    """'B0', 'B50', 'B100': the customary name of a biodiesel fraction."""
    return f"B{100 * fraction:g}"


def nearest_class(fraction: float, classes: tuple[float, ...]) -> int:
    """Index of the class nearest to ``fraction`` (ties go to the lower class)."""
    return int(np.argmin(np.abs(np.asarray(classes) - fraction)))


class BlendMap:
    """References interpolated at an operating point, and the per-cycle blend fraction."""

    def __init__(self, settings: BlendMapSettings) -> None:
        self.classes = settings.classes
        self._weights = ReferenceWeights(
            [(p.speed_rpm, p.main_timing_deg_btdc, p.pilot_pulse_ms) for p in settings.points],
            (settings.speed_scale_rpm, settings.main_timing_scale_deg, settings.pilot_pulse_scale_ms),
        )
        self._knock_int = np.array([p.knock_int for p in settings.points])
        self._mfb75 = np.array([p.mfb75_deg for p in settings.points])
        self._spreads = np.array([(p.knock_int_spread, p.mfb75_spread_deg) for p in settings.points])
        classes = settings.classes
        self._low_limit = classes[0] - (classes[1] - classes[0])
        self._high_limit = classes[-1] + (classes[-1] - classes[-2])

    def references(
        self, speed_rpm: float, main_timing_deg_btdc: float, pilot_pulse_ms: float
    ) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Class means of KnockInt and MFB75 and the two spreads at an operating point.

        Inverse-squared-distance weighting (Shepard) of the reference points in the scaled
        operating space; at a reference point, that point's values.
        """
        weights = self._weights((speed_rpm, main_timing_deg_btdc, pilot_pulse_ms))
        knock_int = weights @ self._knock_int
        mfb75 = weights @ self._mfb75
        knock_spread, mfb75_spread = weights @ self._spreads
        return knock_int, mfb75, float(knock_spread), float(mfb75_spread)

    def fraction(
        self,
        speed_rpm: float,
        main_timing_deg_btdc: float,
        pilot_pulse_ms: float,
        knock_int: float,
        mfb75_deg: float,
    ) -> float | None:
        """Blend fraction of one cycle, or None if the class references coincide at this point or an
        input is not finite (so a bad operating point never reaches the smoothing)."""
        inputs = (speed_rpm, main_timing_deg_btdc, pilot_pulse_ms, knock_int, mfb75_deg)
        if not all(math.isfinite(v) for v in inputs):
            return None
        ref_k, ref_m, spread_k, spread_m = self.references(speed_rpm, main_timing_deg_btdc, pilot_pulse_ms)
        # Plain floats: a handful of classes, where numpy's per-call overhead would dominate.
        refs = list(zip((ref_k / spread_k).tolist(), (ref_m / spread_m).tolist(), strict=True))
        x, y = knock_int / spread_k, mfb75_deg / spread_m
        last = len(refs) - 2
        best: tuple[float, int, float] | None = None  # (squared miss, segment, position along it)
        for segment in range(last + 1):
            (x0, y0), (x1, y1) = refs[segment], refs[segment + 1]
            dx, dy = x1 - x0, y1 - y0
            length2 = dx * dx + dy * dy
            if length2 == 0:
                continue
            along = ((x - x0) * dx + (y - y0) * dy) / length2
            # Interior segments end at their classes; the two end segments extend beyond them.
            if segment > 0:
                along = max(along, 0.0)
            if segment < last:
                along = min(along, 1.0)
            miss2 = (x - x0 - along * dx) ** 2 + (y - y0 - along * dy) ** 2
            if best is None or miss2 < best[0]:
                best = (miss2, segment, along)
        if best is None:
            return None
        _, segment, along = best
        classes = self.classes
        value = classes[segment] + along * (classes[segment + 1] - classes[segment])
        return min(max(value, self._low_limit), self._high_limit)


class BlendSmoother:
    """Smoothing of per-cycle blend fractions over valid cycles (preallocated, O(N) at most per cycle)."""

    def __init__(self, method: BlendSmoothing, cycles: int) -> None:
        if cycles < 1:
            raise ValueError(f"smoothing needs at least 1 cycle, got {cycles!r}")
        self.method = method
        self.cycles = cycles
        self._ring = np.empty(cycles)
        self._count = 0
        self._value: float | None = None

    @property
    def value(self) -> float | None:
        """Smoothed fraction, or None before the first valid cycle."""
        return self._value

    @property
    def count(self) -> int:
        """Valid cycles seen so far."""
        return self._count

    def reset(self) -> None:
        """Forget all cycles (e.g. after a refuelling)."""
        self._count = 0
        self._value = None

    def add(self, fraction: float) -> float:
        """Add one cycle's fraction and return the smoothed value."""
        self._count += 1
        if self.method == "ewma":
            # Running mean until N cycles have been seen, then weight 1/N: no start-up bias.
            weight = 1.0 / min(self._count, self.cycles)
            previous = fraction if self._value is None else self._value
            self._value = previous + weight * (fraction - previous)
            return self._value
        self._ring[(self._count - 1) % self.cycles] = fraction
        filled = self._ring[: min(self._count, self.cycles)]
        self._value = float(np.median(filled) if self.method == "median" else filled.mean())
        return self._value


@dataclass(frozen=True, slots=True)
class BlendSample:
    """One labelled cycle for fitting: its operating point, features and true biodiesel fraction."""

    speed_rpm: float
    main_timing_deg_btdc: float
    pilot_pulse_ms: float
    knock_int: float
    mfb75_deg: float
    blend_fraction: float


def fit_blend_map(
    samples: Iterable[BlendSample],
    classes: tuple[float, ...] = (0.0, 0.5, 1.0),
    class_tolerance: float = 1e-6,
) -> BlendMapSettings:
    """Fit the blend map from labelled cycles: class means and pooled spreads per operating point.

    Every operating point present must have at least one cycle of every class and more cycles than
    classes (to estimate the spread); axis scales are the smallest gap between distinct values on
    each axis (1 unit for an axis with one value). Raises ValueError naming what is missing.
    """
    groups: dict[tuple[float, float, float], dict[int, list[tuple[float, float]]]] = defaultdict(
        lambda: defaultdict(list)
    )
    class_values = np.asarray(classes, dtype=float)
    for sample in samples:
        offsets = np.abs(class_values - sample.blend_fraction)
        label = int(np.argmin(offsets))
        if offsets[label] > class_tolerance:
            raise ValueError(f"sample blend {sample.blend_fraction!r} is none of the classes {classes!r}")
        key = (float(sample.speed_rpm), float(sample.main_timing_deg_btdc), float(sample.pilot_pulse_ms))
        groups[key][label].append((sample.knock_int, sample.mfb75_deg))
    if not groups:
        raise ValueError("no samples to fit the blend map from")
    points = [_fit_point(key, by_class, classes) for key, by_class in sorted(groups.items())]
    return BlendMapSettings(
        classes=tuple(float(c) for c in classes),
        speed_scale_rpm=axis_scale(key[0] for key in groups),
        main_timing_scale_deg=axis_scale(key[1] for key in groups),
        pilot_pulse_scale_ms=axis_scale(key[2] for key in groups),
        points=tuple(points),
    )


def _fit_point(
    key: tuple[float, float, float],
    by_class: dict[int, list[tuple[float, float]]],
    classes: tuple[float, ...],
) -> BlendPoint:
    missing = [blend_class_name(classes[c]) for c in range(len(classes)) if not by_class.get(c)]
    if missing:
        raise ValueError(f"operating point {key!r}: no samples of {', '.join(missing)}")
    features = [np.asarray(by_class[c], dtype=float) for c in range(len(classes))]
    means = np.array([f.mean(axis=0) for f in features])
    total = sum(len(f) for f in features)
    if total <= len(classes):
        raise ValueError(
            f"operating point {key!r}: {total} samples cannot give a spread for {len(classes)} classes"
        )
    residual2 = sum(((f - m) ** 2).sum(axis=0) for f, m in zip(features, means, strict=True))
    spread = np.sqrt(residual2 / (total - len(classes)))
    if (spread <= 0).any():
        raise ValueError(f"operating point {key!r}: a feature has no cycle-to-cycle spread")
    return BlendPoint(
        speed_rpm=key[0],
        main_timing_deg_btdc=key[1],
        pilot_pulse_ms=key[2],
        knock_int=tuple(float(v) for v in means[:, 0]),
        mfb75_deg=tuple(float(v) for v in means[:, 1]),
        knock_int_spread=float(spread[0]),
        mfb75_spread_deg=float(spread[1]),
    )
