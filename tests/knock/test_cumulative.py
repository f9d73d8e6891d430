"""The cumulative-crossing MFB75 estimator against hand-built KnockIntCA sequences, and its fit.

Values are binary fractions so that the cases at a threshold are exact.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ecu_runtime.calibration.knock_section import CumulativeMapSection
from ecu_runtime.knock.cumulative import (
    MIN_INTEGRAL_SHARE,
    CumulativeMap,
    CumulativeSample,
    crossing_angles,
    fit_cumulative_map,
    regressors,
)
from ecu_runtime.knock.from_calibration import cumulative_map_settings
from ecu_runtime.knock.maps import ReferenceWeights
from ecu_runtime.knock.settings import CumulativeMapSettings

HALF = np.array([0.5])
QUARTILES = np.array([0.25, 0.5, 0.75])


def _ca(*values: float) -> np.ndarray:
    return np.array(values, dtype=float)


def _point(speed: float, main: float, pilot: float, intercept: float, gains: list[float], log_gain: float):
    return {
        "speed_rpm": speed,
        "load_imep_bar": 5.0,
        "main_timing_deg_btdc": main,
        "pilot_pulse_ms": pilot,
        "intercept_deg": intercept,
        "crossing_gains": gains,
        "log_integral_gain_deg": log_gain,
    }


def _map(*points: dict, min_window_integral: float = 1.0, fractions=(0.5,)) -> CumulativeMapSettings:
    """A validated cumulative map section's settings."""
    return cumulative_map_settings(
        CumulativeMapSection.model_validate(
            {
                "fractions": list(fractions),
                "min_window_integral": min_window_integral,
                "speed_scale_rpm": 300.0,
                "load_scale_bar": 1.0,
                "main_timing_scale_deg": 3.0,
                "pilot_pulse_scale_ms": 0.1,
                "points": list(points),
            }
        )
    )


# --- crossing angles -------------------------------------------------------------------------------


def test_level_reached_at_the_end_of_a_degree_gives_that_boundary() -> None:
    # total 2, half = 1, reached exactly when degree 2 ([2, 3)) is complete
    assert crossing_angles(_ca(0, 0, 1, 1, 0), 0, HALF) == pytest.approx([3.0])


def test_level_just_beyond_a_boundary_lies_inside_the_next_degree() -> None:
    # 0.625 of 2 = 1.25: a quarter into degree 3
    assert crossing_angles(_ca(0, 0, 1, 1, 0), 0, np.array([0.625])) == pytest.approx([3.25])


def test_crossings_are_linear_within_a_degree_and_follow_first_deg() -> None:
    assert crossing_angles(_ca(0, 4, 0), 0, QUARTILES) == pytest.approx([1.25, 1.5, 1.75])
    assert crossing_angles(_ca(0, 4, 0), -10, QUARTILES) == pytest.approx([-8.75, -8.5, -8.25])


def test_silent_degrees_after_the_level_do_not_move_the_crossing() -> None:
    # half of 2 is reached at the end of degree 0; degrees 1 and 2 add nothing
    assert crossing_angles(_ca(1, 0, 0, 1), 0, HALF) == pytest.approx([1.0])


def test_a_trace_without_energy_has_no_crossing() -> None:
    assert crossing_angles(np.zeros(10), 0, HALF) is None
    assert crossing_angles(np.empty(0), 0, HALF) is None


# --- regressors and the minimum window integral ------------------------------------------------------


def test_regressors_are_one_the_crossings_and_the_log_of_the_total() -> None:
    inputs = regressors(_ca(0, 2, 2, 0), -1, QUARTILES, 1.0)
    assert inputs is not None
    np.testing.assert_allclose(inputs, [1.0, 0.5, 1.0, 1.5, math.log(4.0)])


def test_window_total_equal_to_the_minimum_is_read() -> None:
    assert regressors(_ca(0, 1, 1, 0), 0, HALF, 2.0) is not None


def test_window_total_just_below_the_minimum_is_too_quiet() -> None:
    assert regressors(_ca(0, 1, 1, 0), 0, HALF, 2.0000001) is None


def test_non_finite_trace_gives_no_regressors() -> None:
    assert regressors(_ca(0, math.nan, 1, 0), 0, HALF, 0.5) is None


# --- the map -----------------------------------------------------------------------------------------


def test_at_a_reference_point_the_estimate_is_that_points_linear_form() -> None:
    section = _map(_point(1500.0, 10.0, 0.0, 2.0, [1.25], -0.5), _point(1200.0, 4.0, 0.2, 9.0, [0.5], 0.0))
    estimator = CumulativeMap(section, 0, 40)
    ca = _ca(0, 0, 0, 0, 0, 0, 0, 0, 4, 4)  # half of 8 at 9.0
    assert estimator.mfb75(ca, 1500.0, 5.0, 10.0, 0.0) == pytest.approx(
        2.0 + 1.25 * 9.0 - 0.5 * math.log(8.0)
    )
    assert estimator.mfb75(ca, 1200.0, 5.0, 4.0, 0.2) == pytest.approx(9.0 + 0.5 * 9.0)


def test_midway_between_two_points_the_estimates_are_averaged() -> None:
    section = _map(_point(1500.0, 10.0, 0.0, 2.0, [1.0], 0.0), _point(1500.0, 16.0, 0.0, 6.0, [1.0], 0.0))
    ca = _ca(0, 0, 0, 0, 2, 2)  # half of 4 at 5.0
    assert CumulativeMap(section, 0, 40).mfb75(ca, 1500.0, 5.0, 13.0, 0.0) == pytest.approx(5.0 + 4.0)


def test_estimate_at_the_window_end_is_kept_and_beyond_it_dropped() -> None:
    ca = _ca(0, 2, 2, 0)
    at_end = _map(_point(1500.0, 10.0, 0.0, 40.0, [0.0], 0.0))
    beyond = _map(_point(1500.0, 10.0, 0.0, 40.0 + 2**-20, [0.0], 0.0))
    assert CumulativeMap(at_end, -10, 40).mfb75(ca, 1500.0, 5.0, 10.0, 0.0) == 40.0
    assert CumulativeMap(beyond, -10, 40).mfb75(ca, 1500.0, 5.0, 10.0, 0.0) is None


def test_estimate_before_the_window_start_is_dropped() -> None:
    ca = _ca(0, 2, 2, 0)
    assert (
        CumulativeMap(_map(_point(1500.0, 10.0, 0.0, -10.0, [0.0], 0.0)), -10, 40).mfb75(
            ca, 1500.0, 5.0, 10.0, 0.0
        )
        == -10.0
    )
    assert (
        CumulativeMap(_map(_point(1500.0, 10.0, 0.0, -10.5, [0.0], 0.0)), -10, 40).mfb75(
            ca, 1500.0, 5.0, 10.0, 0.0
        )
        is None
    )


def test_quiet_window_or_unknown_operating_point_gives_no_estimate() -> None:
    estimator = CumulativeMap(
        _map(_point(1500.0, 10.0, 0.0, 2.0, [1.0], 0.0), min_window_integral=4.0), 0, 40
    )
    assert estimator.mfb75(_ca(0, 1, 2, 0.5), 1500.0, 5.0, 10.0, 0.0) is None  # total 3.5 < 4
    assert estimator.mfb75(_ca(0, 2, 2, 0), 1500.0, 5.0, 10.0, 0.0) is not None  # total 4
    assert estimator.mfb75(_ca(0, 2, 2, 0), math.nan, 5.0, 10.0, 0.0) is None


def test_reference_weights_pick_a_point_exactly_and_remember_the_last_query() -> None:
    weights = ReferenceWeights([(1500.0, 10.0), (1200.0, 4.0)], (300.0, 3.0))
    np.testing.assert_array_equal(weights((1200.0, 4.0)), [0.0, 1.0])
    far = weights((1500.0, 7.0))  # scaled: 1 unit from the first point, sqrt(2) from the second
    np.testing.assert_allclose(far, [2 / 3, 1 / 3])
    assert weights((1500.0, 7.0)) is far
    with pytest.raises(ValueError, match="one coordinate per scale"):
        ReferenceWeights([(1500.0, 10.0)], (300.0,))


# --- the fit -----------------------------------------------------------------------------------------


def _samples(rng: np.random.Generator, key: tuple[float, float, float], coefficients, cycles: int):
    """Random bursts in KnockIntCA whose true MFB75 is exactly linear in the regressors."""
    out = []
    for _ in range(cycles):
        ca = rng.uniform(0.0, 0.1, 50)
        onset = rng.integers(12, 30)
        ca[onset : onset + 6] += rng.uniform(0.5, 3.0, 6)
        inputs = regressors(ca, -10, QUARTILES, 0.0)
        assert inputs is not None
        out.append(CumulativeSample(key[0], 5.0, key[1], key[2], ca, float(np.dot(coefficients, inputs))))
    return out


def test_fit_recovers_per_point_coefficients_the_minimum_and_the_scales() -> None:
    rng = np.random.default_rng(3)
    truth = {
        (1500.0, 13.0, 0.0): [1.0, 0.5, 0.25, 0.5, -1.5],
        (1200.0, 4.0, 0.3): [9.0, 0.0, 0.75, 0.0, -1.0],
    }
    samples = [s for key, c in truth.items() for s in _samples(rng, key, c, 40)]
    fitted = fit_cumulative_map(samples, -10, (0.25, 0.5, 0.75))
    assert fitted.fractions == (0.25, 0.5, 0.75)
    assert fitted.min_window_integral == pytest.approx(
        MIN_INTEGRAL_SHARE * min(s.knock_int_ca.sum() for s in samples)
    )
    assert (
        fitted.speed_scale_rpm,
        fitted.main_timing_scale_deg,
        fitted.pilot_pulse_scale_ms,
    ) == pytest.approx((300.0, 9.0, 0.3))
    assert fitted.load_scale_bar == 1.0
    for point in fitted.points:
        c = truth[(point.speed_rpm, point.main_timing_deg_btdc, point.pilot_pulse_ms)]
        got = [point.intercept_deg, *point.crossing_gains, point.log_integral_gain_deg]
        np.testing.assert_allclose(got, c, atol=1e-8)
    assert cumulative_map_settings(CumulativeMapSection.model_validate(dataclasses.asdict(fitted))) == fitted
    estimator = CumulativeMap(fitted, -10, 40)
    s = samples[0]
    assert estimator.mfb75(s.knock_int_ca, s.speed_rpm, 5.0, s.main_timing_deg_btdc, s.pilot_pulse_ms) == (
        pytest.approx(s.mfb75_true_deg)
    )


def test_fit_needs_more_cycles_than_coefficients_per_point() -> None:
    samples = _samples(np.random.default_rng(4), (1500.0, 13.0, 0.0), [1.0, 0.5, 0.25, 0.5, -1.5], 5)
    with pytest.raises(ValueError, match=r"\(1500.0, 5.0, 13.0, 0.0\): 5 cycles for 5 coefficients"):
        fit_cumulative_map(samples, -10, (0.25, 0.5, 0.75))
    assert len(fit_cumulative_map(samples + samples[:1], -10, (0.25, 0.5, 0.75)).points) == 1


def test_fit_refuses_crossings_that_do_not_vary() -> None:
    (sample,) = _samples(np.random.default_rng(5), (1500.0, 13.0, 0.0), [1.0, 0.5, 0.25, 0.5, -1.5], 1)
    with pytest.raises(ValueError, match="do not vary independently"):
        fit_cumulative_map([sample] * 10, -10, (0.25, 0.5, 0.75))


def test_fit_refuses_no_samples_or_a_silent_window() -> None:
    with pytest.raises(ValueError, match="no samples"):
        fit_cumulative_map([], -10, (0.5,))
    silent = CumulativeSample(1500.0, 5.0, 13.0, 0.0, np.zeros(50), 8.0)
    with pytest.raises(ValueError, match="window total 0"):
        fit_cumulative_map([silent] * 5, -10, (0.5,))
