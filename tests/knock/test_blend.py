"""Blend from KnockInt and MFB75 together: map lookup, per-cycle fraction, smoothing, fitting."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ecu_runtime.calibration.knock_section import BlendMapSection, BlendPoint
from ecu_runtime.knock.blend import (
    BlendMap,
    BlendSample,
    BlendSmoother,
    blend_class_name,
    fit_blend_map,
    nearest_class,
)
from ecu_runtime.knock.from_calibration import blend_map_settings
from ecu_runtime.knock.settings import BlendMapSettings

CLASSES = (0.0, 0.5, 1.0)
# Table 4-3 / 4-2 like: KnockInt B0 < B50 ≈ B100, MFB75 earlier with biodiesel content.
MEANS = {
    (1500.0, 13.0, 0.0): ((18.0, 6.4), (48.0, 5.1), (52.0, 4.0)),
    (1500.0, 10.0, 0.0): ((17.0, 8.6), (48.0, 6.4), (48.0, 5.0)),
    (1200.0, 4.0, 0.25): ((4.4, 11.7), (10.8, 10.3), (12.1, 9.0)),
}
SPREAD = {(1500.0, 13.0, 0.0): (5.0, 0.6), (1500.0, 10.0, 0.0): (5.0, 0.6), (1200.0, 4.0, 0.25): (1.5, 0.6)}


def _samples(cycles: int, seed: int) -> list[BlendSample]:
    rng = np.random.default_rng(seed)
    out = []
    for key, per_class in MEANS.items():
        spread_k, spread_m = SPREAD[key]
        for fraction, (knock_int, mfb75) in zip(CLASSES, per_class, strict=True):
            for _ in range(cycles):
                out.append(
                    BlendSample(
                        *key,
                        knock_int=knock_int + spread_k * rng.standard_normal(),
                        mfb75_deg=mfb75 + spread_m * rng.standard_normal(),
                        blend_fraction=fraction,
                    )
                )
    return out


@pytest.fixture(scope="module")
def fitted() -> BlendMapSettings:
    return fit_blend_map(_samples(200, seed=1))


def test_fit_recovers_class_means_and_spreads(fitted: BlendMapSettings) -> None:
    by_key = {(p.speed_rpm, p.main_timing_deg_btdc, p.pilot_pulse_ms): p for p in fitted.points}
    assert set(by_key) == set(MEANS)
    for key, per_class in MEANS.items():
        point = by_key[key]
        np.testing.assert_allclose(point.knock_int, [k for k, _ in per_class], atol=4 * SPREAD[key][0] / 14)
        np.testing.assert_allclose(point.mfb75_deg, [m for _, m in per_class], atol=4 * SPREAD[key][1] / 14)
        assert point.knock_int_spread == pytest.approx(SPREAD[key][0], rel=0.1)
        assert point.mfb75_spread_deg == pytest.approx(SPREAD[key][1], rel=0.1)


def test_fit_scales_are_the_smallest_gaps_between_calibration_values(fitted: BlendMapSettings) -> None:
    assert (fitted.speed_scale_rpm, fitted.main_timing_scale_deg, fitted.pilot_pulse_scale_ms) == (
        300.0,
        3.0,
        0.25,
    )


def test_fit_result_is_a_valid_calibration_section_of_the_same_settings(fitted: BlendMapSettings) -> None:
    assert blend_map_settings(BlendMapSection.model_validate(dataclasses.asdict(fitted))) == fitted


def test_fit_refuses_a_point_without_every_class() -> None:
    samples = [s for s in _samples(5, seed=2) if not (s.speed_rpm == 1200.0 and s.blend_fraction == 0.5)]
    with pytest.raises(ValueError, match=r"\(1200.0, 4.0, 0.25\): no samples of B50"):
        fit_blend_map(samples)


def test_fit_refuses_an_unknown_blend_label() -> None:
    with pytest.raises(ValueError, match="none of the classes"):
        fit_blend_map([BlendSample(1500.0, 13.0, 0.0, 20.0, 6.0, 0.2)])


def test_fit_refuses_too_few_samples_or_no_scatter() -> None:
    one_each = [BlendSample(1500.0, 13.0, 0.0, 20.0 + c, 6.0 - c, c) for c in CLASSES]
    with pytest.raises(ValueError, match="cannot give a spread"):
        fit_blend_map(one_each)
    with pytest.raises(ValueError, match="no cycle-to-cycle spread"):
        fit_blend_map(one_each * 2)
    with pytest.raises(ValueError, match="no samples"):
        fit_blend_map([])


def _one_point_map(knock_int: tuple[float, ...], mfb75: tuple[float, ...]) -> BlendMap:
    point = BlendPoint(
        speed_rpm=1500.0,
        main_timing_deg_btdc=13.0,
        pilot_pulse_ms=0.0,
        knock_int=knock_int,
        mfb75_deg=mfb75,
        knock_int_spread=5.0,
        mfb75_spread_deg=0.5,
    )
    section = BlendMapSection(
        classes=CLASSES,
        speed_scale_rpm=300.0,
        main_timing_scale_deg=3.0,
        pilot_pulse_scale_ms=0.1,
        points=(point,),
    )
    return BlendMap(blend_map_settings(section))


def test_class_references_give_their_own_fraction() -> None:
    blend = _one_point_map((18.0, 48.0, 52.0), (6.4, 5.1, 4.0))
    for fraction, k, m in zip(CLASSES, (18.0, 48.0, 52.0), (6.4, 5.1, 4.0), strict=True):
        assert blend.fraction(1500.0, 13.0, 0.0, k, m) == pytest.approx(fraction)


def test_point_between_two_references_gives_the_fraction_between() -> None:
    blend = _one_point_map((18.0, 48.0, 52.0), (6.4, 5.1, 4.0))
    assert blend.fraction(1500.0, 13.0, 0.0, 33.0, 5.75) == pytest.approx(0.25)


def test_mfb75_separates_classes_that_knock_int_does_not() -> None:
    blend = _one_point_map((18.0, 50.0, 50.0), (6.4, 5.1, 4.0))
    assert blend.fraction(1500.0, 13.0, 0.0, 50.0, 5.1) == pytest.approx(0.5)
    assert blend.fraction(1500.0, 13.0, 0.0, 50.0, 4.55) == pytest.approx(0.75)
    assert blend.fraction(1500.0, 13.0, 0.0, 50.0, 4.0) == pytest.approx(1.0)


def test_extrapolation_beyond_end_classes_is_bounded_by_one_class_step() -> None:
    blend = _one_point_map((18.0, 48.0, 52.0), (6.4, 5.1, 4.0))
    # Half a class step beyond B0 along the B0 -> B50 direction (18 - 15, 6.4 + 0.65):
    assert blend.fraction(1500.0, 13.0, 0.0, 3.0, 7.05) == pytest.approx(-0.25)
    assert blend.fraction(1500.0, 13.0, 0.0, 500.0, -20.0) == 1.5
    assert blend.fraction(1500.0, 13.0, 0.0, 0.0, 40.0) == -0.5


def test_non_finite_inputs_give_no_fraction() -> None:
    blend = _one_point_map((18.0, 48.0, 52.0), (6.4, 5.1, 4.0))
    assert blend.fraction(1500.0, float("nan"), 0.0, 30.0, 5.0) is None
    assert blend.fraction(1500.0, 13.0, 0.0, float("inf"), 5.0) is None


def test_coinciding_references_give_no_fraction() -> None:
    blend = _one_point_map((20.0, 20.0, 20.0), (6.0, 6.0, 6.0))
    assert blend.fraction(1500.0, 13.0, 0.0, 20.0, 6.0) is None


def test_references_are_exact_at_points_and_inverse_square_weighted_between(fitted: BlendMapSettings) -> None:
    blend = BlendMap(fitted)
    far, at_10, at_13 = fitted.points  # sorted: (1200, 4, 0.25), (1500, 10, 0), (1500, 13, 0)
    knock_int, mfb75, spread_k, spread_m = blend.references(1500.0, 13.0, 0.0)
    np.testing.assert_allclose(knock_int, at_13.knock_int)
    np.testing.assert_allclose(mfb75, at_13.mfb75_deg)
    assert (spread_k, spread_m) == pytest.approx((at_13.knock_int_spread, at_13.mfb75_spread_deg))
    # At 11.5°: scaled squared distances 0.25, 0.25 and 1 + 2.5² + 1 = 8.25 (scales 300 rpm, 3°, 0.25 ms).
    weights = np.array([1 / 8.25, 4.0, 4.0]) / (8 + 1 / 8.25)
    _, mfb75, _, _ = blend.references(1500.0, 11.5, 0.0)
    expected = weights @ np.array([far.mfb75_deg, at_10.mfb75_deg, at_13.mfb75_deg])
    np.testing.assert_allclose(mfb75, expected)


def test_forty_cycle_windows_are_classified_right_at_every_condition(fitted: BlendMapSettings) -> None:
    blend = BlendMap(fitted)
    right = total = 0
    for sample_block in np.array_split(np.array(_samples(400, seed=7), dtype=object), 90):
        smoother = BlendSmoother("mean", 40)
        for sample in sample_block:
            value = blend.fraction(
                sample.speed_rpm,
                sample.main_timing_deg_btdc,
                sample.pilot_pulse_ms,
                sample.knock_int,
                sample.mfb75_deg,
            )
            assert value is not None
            smoother.add(value)
        truth = sample_block[0].blend_fraction
        assert smoother.value is not None
        right += nearest_class(smoother.value, CLASSES) == CLASSES.index(truth)
        total += 1
    assert right / total >= 0.95


def test_mean_and_median_smoothing_use_the_last_n_cycles() -> None:
    mean, median = BlendSmoother("mean", 3), BlendSmoother("median", 3)
    for value in (10.0, 0.0, 0.5, 1.0):
        mean.add(value)
        median.add(value)
    assert mean.value == pytest.approx(0.5)
    assert median.value == pytest.approx(0.5)
    median.add(100.0)
    assert median.value == pytest.approx(1.0)


def test_ewma_is_the_running_mean_until_n_cycles_then_weights_one_over_n() -> None:
    ewma = BlendSmoother("ewma", 4)
    for value in (1.0, 0.0, 0.0, 0.0):
        ewma.add(value)
    assert ewma.value == pytest.approx(0.25)
    ewma.add(1.0)
    assert ewma.value == pytest.approx(0.25 + 0.25 * 0.75)


def test_smoother_starts_empty_and_resets() -> None:
    smoother = BlendSmoother("mean", 40)
    assert smoother.value is None
    smoother.add(0.5)
    smoother.reset()
    assert (smoother.value, smoother.count) == (None, 0)


def test_class_names_and_nearest_class() -> None:
    assert [blend_class_name(c) for c in CLASSES] == ["B0", "B50", "B100"]
    assert blend_class_name(0.2) == "B20"
    assert [nearest_class(f, CLASSES) for f in (-0.3, 0.24, 0.26, 0.76, 1.4)] == [0, 0, 1, 2, 2]
