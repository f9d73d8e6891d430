"""KnockDetector end to end on synthetic windows: bursts at known angles, invalid windows, blend."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ecu_runtime.knock.blend import BlendSample, fit_blend_map
from ecu_runtime.knock.cumulative import crossing_angles
from ecu_runtime.knock.detector import KnockDetector, OperatingPoint
from ecu_runtime.knock.window import KnockWindow

from .synthetic import FS_HZ, burst, knock_window, processing, sample_angles

POINT = OperatingPoint(load_imep_bar=5.0, main_timing_deg_btdc=10.0)
ONSETS = np.linspace(3.0, 15.0, 17)


def _window(samples: np.ndarray, start_deg: float, speed_rpm: float, cycle: int = 1) -> KnockWindow:
    return KnockWindow(cycle, start_deg, speed_rpm, FS_HZ, samples)


def _single_resonance(speed_rpm: float, onset_deg: float, amplitude: float, seed: int) -> KnockWindow:
    angles = sample_angles(-15.3, 45.0, speed_rpm)
    noise = 0.03 * np.random.default_rng(seed).standard_normal(angles.size)
    return _window(
        burst(angles, speed_rpm, onset_deg, amplitude, resonances_hz=(7000.0,)) + noise, -15.3, speed_rpm
    )


@pytest.mark.parametrize("speed_rpm", [1200.0, 1500.0, 3000.0])
@pytest.mark.parametrize("resolution", ["degree", "interpolated"])
def test_burst_is_detected_at_its_onset_within_one_degree(speed_rpm: float, resolution: str) -> None:
    detector = KnockDetector(processing(mfb75_resolution=resolution))
    for seed, onset in enumerate(ONSETS):
        result = detector.process(_single_resonance(speed_rpm, onset, 4.0, seed), POINT)
        assert result.valid
        assert result.mfb75_deg is not None
        assert abs(result.mfb75_deg - onset) <= 1.0, (onset, result.mfb75_deg)


@pytest.mark.parametrize("speed_rpm", [1200.0, 1500.0])
def test_beating_resonances_are_detected_within_one_degree_at_the_papers_speeds(speed_rpm: float) -> None:
    # Two resonances beat: the envelope dips every ~2°, and the rule must still find the rise.
    detector = KnockDetector(processing())
    angles = sample_angles(-15.3, 45.0, speed_rpm)
    for seed, onset in enumerate(ONSETS):
        noise = 0.03 * np.random.default_rng(seed).standard_normal(angles.size)
        samples = burst(angles, speed_rpm, onset, 4.0, resonances_hz=(6800.0, 11500.0)) + noise
        result = detector.process(_window(samples, -15.3, speed_rpm), POINT)
        assert result.mfb75_deg is not None and abs(result.mfb75_deg - onset) <= 1.0, (
            onset,
            result.mfb75_deg,
        )


def test_integer_resolution_reports_whole_degrees_and_interpolated_fractions() -> None:
    window = _single_resonance(1500.0, 8.4, 4.0, 0)
    assert float(KnockDetector(processing()).process(window, POINT).mfb75_deg).is_integer()  # type: ignore[arg-type]
    value = KnockDetector(processing(mfb75_resolution="interpolated")).process(window, POINT).mfb75_deg
    assert value is not None and not float(value).is_integer()


def test_offset_is_added_to_the_detected_angle() -> None:
    window = _single_resonance(1500.0, 8.0, 4.0, 0)
    plain = KnockDetector(processing()).process(window, POINT).mfb75_deg
    shifted = KnockDetector(processing(offset_deg=-0.75)).process(window, POINT).mfb75_deg
    assert plain is not None and shifted == pytest.approx(plain - 0.75)


def test_threshold_table_is_looked_up_at_the_window_speed_and_load() -> None:
    # The burst's KnockIntCA peaks at about 2.3: a threshold of 5 (1500 rpm) prevents detection, 0.7 does not.
    table = {"speed_rpm": [1200.0, 1500.0], "load_imep_bar": [5.0], "values": [[0.7], [5.0]]}
    detector = KnockDetector(processing(threshold=table))
    assert detector.process(_single_resonance(1500.0, 8.0, 4.0, 0), POINT).mfb75_deg is None
    assert detector.process(_single_resonance(1200.0, 8.0, 4.0, 0), POINT).mfb75_deg is not None


def test_noise_only_window_is_valid_without_mfb75() -> None:
    samples, start = knock_window(1500.0, 100.0, noise=0.05)
    result = KnockDetector(processing()).process(_window(samples, start, 1500.0), POINT)
    assert result.valid and result.mfb75_deg is None
    assert result.knock_int is not None and result.knock_int < 20 * 0.7 / 5


def test_result_carries_knock_int_ca_over_the_calibrated_window() -> None:
    result = KnockDetector(processing()).process(_single_resonance(1500.0, 8.0, 4.0, 0), POINT)
    assert result.first_deg == -10
    assert result.knock_int_ca.shape == (50,)
    assert result.knock_int == pytest.approx(result.knock_int_ca[10:30].sum())
    assert result.knock_int_ca[:15].max() < 0.7 < result.knock_int_ca[19]


def test_invalid_window_is_answered_and_counted_without_analysis() -> None:
    detector = KnockDetector(processing())
    invalid = KnockWindow(9, -15.0, 1500.0, FS_HZ, np.empty(0), reason="missing_frame")
    result = detector.process(invalid, POINT)
    assert (result.cycle, result.valid, result.reason) == (9, False, "missing_frame")
    assert result.mfb75_deg is None and result.knock_int is None and result.knock_int_ca.size == 0
    assert detector.invalid_cycles == {"missing_frame": 1}


def test_window_not_covering_the_calibrated_window_is_invalid() -> None:
    detector = KnockDetector(processing())
    late_start, start = knock_window(1500.0, 8.0, start_deg=-5.0)
    assert detector.process(_window(late_start, start, 1500.0), POINT).reason == "window_short"
    early_end, start = knock_window(1500.0, 8.0, end_deg=35.0)
    assert detector.process(_window(early_end, start, 1500.0), POINT).reason == "window_short"
    assert detector.invalid_cycles == {"window_short": 2}


def test_sample_rate_whose_nyquist_is_below_the_band_is_invalid() -> None:
    samples, start = knock_window(1500.0, 8.0)
    window = KnockWindow(1, start, 1500.0, 30_000.0, samples)
    assert KnockDetector(processing()).process(window, POINT).reason == "sample_rate"


def test_non_finite_samples_are_invalid_and_leave_the_blend_alone() -> None:
    samples, start = knock_window(1500.0, 8.0)
    samples[100] = np.nan
    detector = KnockDetector(processing())
    assert detector.process(_window(samples, start, 1500.0), POINT).reason == "bad_samples"
    assert detector.invalid_cycles == {"bad_samples": 1}


def test_other_sample_rate_is_filtered_with_its_own_design() -> None:
    detector = KnockDetector(processing())
    angles = sample_angles(-15.3, 45.0, 1500.0, fs_hz=48_000.0)
    samples = burst(angles, 1500.0, 8.0, 4.0, resonances_hz=(7000.0,))
    result = detector.process(KnockWindow(1, -15.3, 1500.0, 48_000.0, samples), POINT)
    assert result.mfb75_deg is not None and abs(result.mfb75_deg - 8.0) <= 1.0


# --- blend end to end: B0 / B50 / B100 differ in knock intensity and in the MFB75 location ---------

BLENDS = {0.0: (1.5, 10.0), 0.5: (4.0, 8.5), 1.0: (4.5, 7.5)}  # fraction: (amplitude, onset °ATDC)


def _blend_cycle(fraction: float, rng: np.random.Generator) -> KnockWindow:
    amplitude, onset = BLENDS[fraction]
    angles = sample_angles(-15.3, 45.0, 1500.0)
    amplitude *= 1 + 0.15 * rng.standard_normal()
    onset += 0.5 * rng.standard_normal()
    samples = burst(angles, 1500.0, onset, amplitude, resonances_hz=(7000.0,))
    return _window(samples + 0.03 * rng.standard_normal(angles.size), -15.3, 1500.0)


def test_blend_is_fitted_from_detector_output_and_then_classified() -> None:
    rng = np.random.default_rng(11)
    detector = KnockDetector(processing())
    samples = []
    for fraction in BLENDS:
        for _ in range(60):
            result = detector.process(_blend_cycle(fraction, rng), POINT)
            if result.mfb75_deg is not None and result.knock_int is not None:
                samples.append(BlendSample(1500.0, 10.0, 0.0, result.knock_int, result.mfb75_deg, fraction))
    blend_map = fit_blend_map(samples)
    for fraction in BLENDS:
        detector = KnockDetector(processing(blend_map=dataclasses.asdict(blend_map)))
        for _ in range(40):
            result = detector.process(_blend_cycle(fraction, rng), POINT)
        assert result.blend_class == f"B{100 * fraction:g}"
        assert result.blend_fraction == pytest.approx(fraction, abs=0.2)


def test_cycles_without_mfb75_or_invalid_do_not_move_the_blend() -> None:
    rng = np.random.default_rng(5)
    detector = KnockDetector(processing())
    samples = [
        BlendSample(1500.0, 10.0, 0.0, r.knock_int, r.mfb75_deg, f)
        for f in BLENDS
        for r in (detector.process(_blend_cycle(f, rng), POINT) for _ in range(20))
        if r.mfb75_deg is not None and r.knock_int is not None
    ]
    detector = KnockDetector(processing(blend_map=dataclasses.asdict(fit_blend_map(samples))))
    first = detector.process(_blend_cycle(1.0, rng), POINT)
    assert first.blend_class == "B100" and first.cycle_blend_fraction is not None
    noise_only, start = knock_window(1500.0, 100.0)
    quiet = detector.process(_window(noise_only, start, 1500.0), POINT)
    invalid = detector.process(KnockWindow(3, 0.0, 1500.0, FS_HZ, np.empty(0), reason="lost"), POINT)
    for result in (quiet, invalid):
        assert result.cycle_blend_fraction is None
        assert (result.blend_fraction, result.blend_class) == (first.blend_fraction, first.blend_class)
    assert detector.smoother.count == 1


def test_without_blend_map_no_blend_is_reported() -> None:
    result = KnockDetector(processing()).process(_single_resonance(1500.0, 8.0, 4.0, 0), POINT)
    assert (result.blend_fraction, result.blend_class, result.cycle_blend_fraction) == (None, None, None)


# --- MFB75 by the cumulative crossings (mfb75_method = "cumulative") -------------------------------


def _cumulative(min_window_integral: float = 2.0, **point: object) -> dict[str, object]:
    """A map whose estimate is the degree where the cumulative KnockIntCA reaches half its total."""
    return {
        "fractions": [0.25, 0.5, 0.75],
        "min_window_integral": min_window_integral,
        "speed_scale_rpm": 300.0,
        "load_scale_bar": 1.0,
        "main_timing_scale_deg": 3.0,
        "pilot_pulse_scale_ms": 0.1,
        "points": [
            {
                "speed_rpm": 1500.0,
                "load_imep_bar": 5.0,
                "main_timing_deg_btdc": 10.0,
                "pilot_pulse_ms": 0.0,
                "intercept_deg": 0.0,
                "crossing_gains": [0.0, 1.0, 0.0],
                "log_integral_gain_deg": 0.0,
                **point,
            }
        ],
    }


def test_cumulative_method_reports_the_mapped_crossing_of_the_trace() -> None:
    detector = KnockDetector(processing(mfb75_method="cumulative", cumulative=_cumulative()))
    result = detector.process(_single_resonance(1500.0, 8.0, 4.0, 0), POINT)
    assert result.mfb75_deg is not None
    crossing = crossing_angles(result.knock_int_ca, result.first_deg, np.array([0.5]))
    assert crossing is not None and result.mfb75_deg == pytest.approx(float(crossing[0]))
    # the burst decays over 10°: half its energy lies a few degrees after its onset
    assert 8.0 < result.mfb75_deg < 16.0


def test_cumulative_method_applies_the_fitted_offset_and_gains() -> None:
    window = _single_resonance(1500.0, 8.0, 4.0, 0)
    plain = KnockDetector(processing(mfb75_method="cumulative", cumulative=_cumulative())).process(
        window, POINT
    )
    mapped = KnockDetector(
        processing(
            mfb75_method="cumulative",
            cumulative=_cumulative(
                intercept_deg=-3.0, crossing_gains=[0.0, 0.5, 0.0], log_integral_gain_deg=1.0
            ),
        )
    ).process(window, POINT)
    assert plain.mfb75_deg is not None
    total = float(plain.knock_int_ca.sum())
    assert mapped.mfb75_deg == pytest.approx(-3.0 + 0.5 * plain.mfb75_deg + math.log(total))


def test_cumulative_method_finds_mfb75_where_the_rule_does_not() -> None:
    # A burst below the rule's threshold: the rule finds nothing, the trace still has its shape.
    window = _single_resonance(1500.0, 8.0, 0.5, 0)
    assert KnockDetector(processing()).process(window, POINT).mfb75_deg is None
    quiet_enough = processing(mfb75_method="cumulative", cumulative=_cumulative(min_window_integral=0.5))
    assert KnockDetector(quiet_enough).process(window, POINT).mfb75_deg is not None


def test_cumulative_method_gives_a_quiet_window_no_mfb75() -> None:
    samples, start = knock_window(1500.0, 100.0, noise=0.05)
    detector = KnockDetector(processing(mfb75_method="cumulative", cumulative=_cumulative()))
    result = detector.process(_window(samples, start, 1500.0), POINT)
    assert result.valid and result.mfb75_deg is None
    assert float(result.knock_int_ca.sum()) < 2.0


def test_rule_method_ignores_a_cumulative_map_kept_beside_it() -> None:
    window = _single_resonance(1500.0, 8.0, 4.0, 0)
    with_map = KnockDetector(processing(mfb75_method="rule", cumulative=_cumulative())).process(window, POINT)
    assert with_map.mfb75_deg == KnockDetector(processing()).process(window, POINT).mfb75_deg


def test_cumulative_mfb75_feeds_the_blend() -> None:
    rng = np.random.default_rng(8)
    plain = KnockDetector(processing(mfb75_method="cumulative", cumulative=_cumulative()))
    samples = [
        BlendSample(1500.0, 10.0, 0.0, r.knock_int, r.mfb75_deg, f)
        for f in BLENDS
        for r in (plain.process(_blend_cycle(f, rng), POINT) for _ in range(30))
        if r.mfb75_deg is not None and r.knock_int is not None
    ]
    blend_map = dataclasses.asdict(fit_blend_map(samples))
    detector = KnockDetector(
        processing(mfb75_method="cumulative", cumulative=_cumulative(), blend_map=blend_map)
    )
    for _ in range(40):
        result = detector.process(_blend_cycle(1.0, rng), POINT)
    assert result.blend_class == "B100" and detector.smoother.count == 40
