"""KnockIntCA (4.6) and KnockInt (4.5) with fractional samples per degree."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.knock.integrals import CrankIntegrator, samples_per_degree


def test_samples_per_degree_is_fs_over_six_n() -> None:
    assert samples_per_degree(60_000.0, 1500.0) == pytest.approx(60_000 / 9000)
    assert samples_per_degree(60_000.0, 6000.0) == pytest.approx(60_000 / 36_000)


@pytest.mark.parametrize("speed_rpm", [1234.0, 1500.0, 6000.0])
def test_constant_signal_gives_one_unit_per_degree_at_any_speed(speed_rpm: float) -> None:
    spd = samples_per_degree(60_000.0, speed_rpm)
    integrator = CrankIntegrator(np.full(int(60 * spd), -2.0), -10.37, spd)  # rectified: 2
    np.testing.assert_allclose(integrator.per_degree(-10, 40), 2.0, rtol=1e-12)


@pytest.mark.parametrize("speed_rpm", [1234.0, 1500.0, 6000.0])
def test_linear_ramp_is_integrated_exactly_between_fractional_boundaries(speed_rpm: float) -> None:
    spd = samples_per_degree(60_000.0, speed_rpm)
    start = 0.29
    angles = start + np.arange(int(50 * spd)) / spd
    integrator = CrankIntegrator(angles.copy(), start, spd)  # |θ| = θ for θ > 0
    degrees = np.arange(1, 41)
    np.testing.assert_allclose(integrator.per_degree(1, 40), degrees + 0.5, rtol=1e-12)


def test_sum_of_degree_integrals_equals_trapezoid_over_the_same_span() -> None:
    spd = samples_per_degree(60_000.0, 1500.0)
    rng = np.random.default_rng(3)
    x = rng.standard_normal(400)
    integrator = CrankIntegrator(x, 0.0, spd)
    expected = np.trapezoid(np.abs(x[: int(20 * spd) + 1]), dx=1 / spd)
    last = int(20 * spd) / spd  # the trapezoid above ends at this sample's angle
    assert integrator.per_degree(0, 20).sum() + integrator.between(20.0, last) == pytest.approx(expected)


def test_knock_int_is_the_integral_from_tdc_to_tdc_plus_20() -> None:
    spd = samples_per_degree(60_000.0, 1500.0)
    integrator = CrankIntegrator(np.full(500, 0.5), -10.0, spd)
    assert integrator.between(0.0, 20.0) == pytest.approx(10.0)
    assert integrator.per_degree(0, 20).sum() == pytest.approx(integrator.between(0.0, 20.0))


def test_rectification_makes_a_sinusoid_integrate_to_its_mean_absolute_value() -> None:
    spd = samples_per_degree(60_000.0, 1500.0)
    t = np.arange(1000) / 60_000.0
    integrator = CrankIntegrator(np.sin(2 * np.pi * 3000.0 * t), 0.0, spd)
    per_degree = integrator.per_degree(0, 100)
    assert per_degree.mean() == pytest.approx(2 / np.pi, rel=0.01)


def test_angles_outside_the_window_are_refused() -> None:
    integrator = CrankIntegrator(np.ones(100), 0.0, 2.0)  # spans 0 .. 49.5°
    assert integrator.covers(0.0, 49.5)
    assert not integrator.covers(-0.1, 10.0)
    with pytest.raises(ValueError, match="outside the window"):
        integrator.per_degree(45, 10)
