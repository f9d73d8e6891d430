"""The composed 25 ms AFR step on an independent simulation of the plant."""

from __future__ import annotations

import pytest

from ecu_runtime.control.from_calibration import build_controller
from tests.conftest import TruePlant

SIGMA = 14.6


def drive(controller, plant, alpha, steps, regen=False, lambda_valid=True):
    results = []
    for _ in range(steps):
        measured = 1.0 / plant.phi_sensor if lambda_valid else None
        result = controller.step(1500.0, 5.0, measured, 1.0 if regen else 1.3, regen)
        plant.advance(alpha * SIGMA * result.fuel.fuel_air_ratio)
        results.append(result)
    return results


@pytest.fixture
def controller(calibration):
    return build_controller(calibration)


@pytest.fixture
def plant():
    return TruePlant(0.08, 0.06, 0.2, 0.025, phi0=1 / 1.3)


def test_open_loop_commands_the_reference_phi(controller, plant):
    result = drive(controller, plant, 1.0, 1)[0]
    assert result.u == pytest.approx(1 / 1.3)
    assert not result.closed_loop


def test_identifies_e85_and_restores_lean_lambda_in_open_loop(controller, plant):
    drive(controller, plant, 1.0, 40)
    result = drive(controller, plant, 9.7 / 14.6, 800)[-1]
    assert result.alpha_hat == pytest.approx(9.7 / 14.6, rel=2e-3)
    assert result.ethanol_percent == pytest.approx(85.0, abs=1.0)
    assert 1.0 / plant.phi_sensor == pytest.approx(1.3, rel=2e-3)


def test_regeneration_closes_the_loop_bumplessly_and_tracks(controller, plant):
    before = drive(controller, plant, 0.9, 200)[-1]
    during = drive(controller, plant, 0.9, 120, regen=True)
    assert during[0].closed_loop
    assert during[0].u == pytest.approx(before.u, abs=1e-9)
    assert during[0].adaptation_inhibited
    assert 1.0 / plant.phi_sensor == pytest.approx(1.0, abs=1e-3)


def test_regeneration_refused_without_valid_lambda(controller, plant):
    drive(controller, plant, 1.0, 10)
    result = drive(controller, plant, 1.0, 5, regen=True, lambda_valid=False)[-1]
    assert not result.closed_loop
    assert result.u == pytest.approx(1.0)  # open-loop feed-forward at the requested reference


def test_non_positive_lambda_is_treated_as_missing(controller, plant):
    drive(controller, plant, 1.0, 10)
    alpha_before = controller.adapter.alpha_hat
    result = controller.step(1500.0, 5.0, 0.0, 1.3, False)
    assert result.alpha_hat == alpha_before
