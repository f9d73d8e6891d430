"""What the knock processing is set with: plain frozen records, made from a calibration's [knock]
section by `knock.from_calibration` (the one place in `knock` that reads it), so that the
processing needs no calibration model and a test or a tool can set it up directly.

Fields mean what the section's keys of the same names mean (`ecu_runtime.calibration.knock_section`
has their units, sources and rules); the section has validated them. The fitters
(`fit_blend_map`, `fit_cumulative_map`) return these records too: `dataclasses.asdict` of one is
the data of its calibration section, which validates it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

BlendSmoothing = Literal["mean", "median", "ewma"]
Mfb75Method = Literal["rule", "cumulative"]
Mfb75Resolution = Literal["degree", "interpolated"]


@dataclass(frozen=True)
class SpeedLoadTable:
    """``values[i][j]`` at ``speed_rpm[i]`` and ``load_imep_bar[j]`` (breakpoints increasing)."""

    speed_rpm: tuple[float, ...]
    load_imep_bar: tuple[float, ...]
    values: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class BlendPoint:
    """Every blend class's mean KnockInt and MFB75 at one operating point, and their spreads."""

    speed_rpm: float
    main_timing_deg_btdc: float
    pilot_pulse_ms: float
    knock_int: tuple[float, ...]
    mfb75_deg: tuple[float, ...]
    knock_int_spread: float
    mfb75_spread_deg: float


@dataclass(frozen=True)
class BlendMapSettings:
    classes: tuple[float, ...]
    speed_scale_rpm: float
    main_timing_scale_deg: float
    pilot_pulse_scale_ms: float
    points: tuple[BlendPoint, ...]


@dataclass(frozen=True)
class CumulativePoint:
    """The cumulative estimator's coefficients at one operating point."""

    speed_rpm: float
    load_imep_bar: float
    main_timing_deg_btdc: float
    pilot_pulse_ms: float
    intercept_deg: float
    crossing_gains: tuple[float, ...]
    log_integral_gain_deg: float


@dataclass(frozen=True)
class CumulativeMapSettings:
    fractions: tuple[float, ...]
    min_window_integral: float
    speed_scale_rpm: float
    load_scale_bar: float
    main_timing_scale_deg: float
    pilot_pulse_scale_ms: float
    points: tuple[CumulativePoint, ...]


@dataclass(frozen=True)
class KnockSettings:
    sample_rate_hz: float
    band_low_hz: float
    band_high_hz: float
    filter_order: int
    window_start_deg: int
    window_end_deg: int
    knock_int_end_deg: float
    threshold: float | SpeedLoadTable
    ratio: float
    offset_deg: float | SpeedLoadTable
    mfb75_resolution: Mfb75Resolution
    blend_smoothing: BlendSmoothing
    blend_smoothing_cycles: int
    blend_map: BlendMapSettings | None
    load_imep_bar: float
    main_timing_deg_btdc: float
    pilot_pulse_ms: float
    mfb75_method: Mfb75Method
    cumulative: CumulativeMapSettings | None
