"""The knock task's signal processing for one cycle: window → MFB75, KnockInt, blend (Chapter 4).

Band-pass (Section 4.3) → rectify → KnockIntCA per crank degree (4.6) and KnockInt (4.5) →
MFB75 by the calibrated method (``mfb75_method``: the rule (4.7)-(4.9) plus the offset, or the
cumulative-crossing estimator of :mod:`~ecu_runtime.knock.cumulative`) → per-cycle blend fraction
from KnockInt and MFB75 together → smoothing over cycles. No CAN and no scheduling here: the
caller feeds windows from :class:`~ecu_runtime.knock.window.WindowAssembler` with the operating
point the ECU commanded.

A cycle is valid when its window is complete and covers the calibrated analysis window; a valid
cycle may still have no MFB75 (the rule found no degree, or the window was too quiet to read),
and then it does not update the blend, which needs both features. Invalid cycles are counted by
reason and leave the blend unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ecu_runtime.knock.bandpass import BandPass
from ecu_runtime.knock.blend import BlendMap, BlendSmoother, blend_class_name, nearest_class
from ecu_runtime.knock.cumulative import CumulativeMap
from ecu_runtime.knock.integrals import CrankIntegrator
from ecu_runtime.knock.maps import SpeedLoadLookup
from ecu_runtime.knock.mfb75 import detect_mfb75_degree, interpolate_crossing
from ecu_runtime.knock.settings import KnockSettings
from ecu_runtime.knock.window import KnockWindow

__all__ = ["DETECTOR_REASONS", "KnockDetector", "KnockResult", "OperatingPoint"]

DETECTOR_REASONS = ("sample_rate", "window_short", "bad_samples")
"""Reasons a complete window cannot be analysed: band above its Nyquist, not covering the calibrated
window, or samples that are not finite (only possible for windows not made by the assembler)."""

_EMPTY = np.empty(0)
_EMPTY.setflags(write=False)


@dataclass(frozen=True, slots=True)
class OperatingPoint:
    """What the ECU commanded for this cycle: the load for the threshold and offset maps, all three
    (with the speed) for the cumulative map, the injection settings for the blend map."""

    load_imep_bar: float
    main_timing_deg_btdc: float
    pilot_pulse_ms: float = 0.0


@dataclass(frozen=True, slots=True)
class KnockResult:
    """One cycle's answer (what ECU_KNOCK carries, and the KnockIntCA trace for plots).

    ``knock_int_ca[k]`` is KnockIntCA(first_deg + k). ``blend_fraction`` and ``blend_class`` are
    the smoothed estimate after this cycle (None until a cycle has contributed);
    ``cycle_blend_fraction`` is this cycle's own, before smoothing.
    """

    cycle: int
    reason: str | None
    mfb75_deg: float | None
    knock_int: float | None
    knock_int_ca: np.ndarray
    first_deg: int
    blend_fraction: float | None
    blend_class: str | None
    cycle_blend_fraction: float | None

    @property
    def valid(self) -> bool:
        return self.reason is None


class KnockDetector:
    """Processes complete windows with one ``[knock]`` calibration; keeps only the blend smoothing."""

    def __init__(self, settings: KnockSettings) -> None:
        self.settings = settings
        self.bandpass = BandPass(settings.band_low_hz, settings.band_high_hz, settings.filter_order)
        self.bandpass.sos(settings.sample_rate_hz)  # design now, not in the first cycle
        self._threshold = SpeedLoadLookup(settings.threshold)
        self._offset = SpeedLoadLookup(settings.offset_deg)
        self._first_deg = settings.window_start_deg
        self._bins = settings.window_end_deg - settings.window_start_deg
        self._span_end = max(float(settings.window_end_deg), settings.knock_int_end_deg)
        self.cumulative = (
            CumulativeMap(settings.cumulative, settings.window_start_deg, settings.window_end_deg)
            if settings.mfb75_method == "cumulative" and settings.cumulative is not None
            else None
        )
        self.blend_map = None if settings.blend_map is None else BlendMap(settings.blend_map)
        self.smoother = BlendSmoother(settings.blend_smoothing, settings.blend_smoothing_cycles)
        self.invalid_cycles: dict[str, int] = {}

    def process(self, window: KnockWindow, point: OperatingPoint) -> KnockResult:
        """Analyse one window (valid or not); never raises for a window the assembler produced."""
        reason = window.reason or self._unusable(window)
        if reason is not None:
            return self._invalid(window.cycle, reason)
        settings = self.settings
        filtered = self.bandpass.apply(window.samples, window.fs_hz)
        integrator = CrankIntegrator(filtered, window.start_deg, window.samples_per_deg)
        per_degree = integrator.per_degree(self._first_deg, self._bins)
        knock_int = integrator.between(0.0, settings.knock_int_end_deg)
        if not math.isfinite(knock_int + float(per_degree.sum())):  # all >= 0: finite sum iff all finite
            return self._invalid(window.cycle, "bad_samples")
        mfb75 = self._mfb75(per_degree, window.speed_rpm, point)
        cycle_fraction: float | None = None
        if mfb75 is not None and self.blend_map is not None:
            cycle_fraction = self.blend_map.fraction(
                window.speed_rpm, point.main_timing_deg_btdc, point.pilot_pulse_ms, knock_int, mfb75
            )
            if cycle_fraction is not None:
                self.smoother.add(cycle_fraction)
        per_degree.setflags(write=False)
        return self._result(window.cycle, None, mfb75, knock_int, per_degree, cycle_fraction)

    def _mfb75(self, per_degree: np.ndarray, speed_rpm: float, point: OperatingPoint) -> float | None:
        """MFB75 by the calibrated method, or None when it finds none in this cycle."""
        if self.cumulative is not None:
            return self.cumulative.mfb75(
                per_degree, speed_rpm, point.load_imep_bar, point.main_timing_deg_btdc, point.pilot_pulse_ms
            )
        threshold = self._threshold(speed_rpm, point.load_imep_bar)
        degree = detect_mfb75_degree(per_degree, self._first_deg, threshold, self.settings.ratio)
        if degree is None:
            return None
        located = (
            interpolate_crossing(per_degree, self._first_deg, degree, threshold)
            if self.settings.mfb75_resolution == "interpolated"
            else float(degree)
        )
        return located + self._offset(speed_rpm, point.load_imep_bar)

    def _invalid(self, cycle: int, reason: str) -> KnockResult:
        self.invalid_cycles[reason] = self.invalid_cycles.get(reason, 0) + 1
        return self._result(cycle, reason, None, None, _EMPTY, None)

    def _unusable(self, window: KnockWindow) -> str | None:
        """Why a complete window cannot be analysed with this calibration, if it cannot."""
        if not self.bandpass.supports(window.fs_hz):
            return "sample_rate"
        end = window.start_deg + (window.samples.size - 1) / window.samples_per_deg
        too_short = window.samples.size < self.bandpass.min_samples(window.fs_hz)
        if too_short or window.start_deg > self._first_deg or end < self._span_end:
            return "window_short"
        return None

    def _result(
        self,
        cycle: int,
        reason: str | None,
        mfb75: float | None,
        knock_int: float | None,
        per_degree: np.ndarray,
        cycle_fraction: float | None,
    ) -> KnockResult:
        smoothed = self.smoother.value
        blend_class = None
        if smoothed is not None and self.blend_map is not None:
            classes = self.blend_map.classes
            smoothed = min(max(smoothed, classes[0]), classes[-1])
            blend_class = blend_class_name(classes[nearest_class(smoothed, classes)])
        return KnockResult(
            cycle,
            reason,
            mfb75,
            knock_int,
            per_degree,
            self._first_deg,
            smoothed,
            blend_class,
            cycle_fraction,
        )
