"""LQ-integral tracker: bumpless engagement, exact tracking under gain error, anti-windup."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.control.design import kalman_gain, lq_integral_gain
from ecu_runtime.control.estimator import StateEstimator
from ecu_runtime.control.plant import TimeConstants, discretise, matrix3, vector3
from ecu_runtime.control.tracker import LqIntegralTracker
from tests.conftest import PAPER_Q, TruePlant

PLANT = discretise(TimeConstants(0.08, 0.06, 0.2), 0.025)
A, B = matrix3(PLANT.A), vector3(PLANT.B.ravel())
KF = vector3(kalman_gain(PLANT, 1.0, 0.0005).Kf)
DESIGN = lq_integral_gain(PLANT, PAPER_Q, 100.0)
KX, KE, KR = vector3(DESIGN.Kx), float(DESIGN.Ke), 2.2992


def run_closed_loop(gain_error: float, r: float, steps: int, u_max: float = 1.4):
    """Estimator + tracker on a plant whose delivered Φ is (1 + δ)·u, from lean steady state."""
    plant = TruePlant(0.08, 0.06, 0.2, 0.025, phi0=(1 + gain_error) / 1.3)
    estimator, tracker = StateEstimator(), LqIntegralTracker(0.5, u_max)
    estimator.reset(plant.phi_sensor)
    u_prev = 1 / 1.3
    commands, outputs = [], []
    for k in range(steps):
        y = plant.phi_sensor
        x_hat = estimator.step(y, u_prev, A, B, KF)
        if k == 0:
            tracker.engage(x_hat, r, u_prev, KX, KE, KR)
        u_prev = tracker.step(x_hat, y, r, KX, KE, KR)
        plant.advance((1 + gain_error) * u_prev)
        commands.append(u_prev)
        outputs.append(y)
    return np.array(commands), np.array(outputs), tracker


def test_engagement_is_bumpless():
    commands, _, _ = run_closed_loop(0.0, r=1.0, steps=1)
    assert commands[0] == pytest.approx(1 / 1.3, abs=1e-12)


@pytest.mark.parametrize("gain_error", [-0.336, 0.0, 0.3, 0.505])
def test_tracks_reference_exactly_despite_fuel_gain_error(gain_error):
    # δ = −0.336 needs u = 1.51, so the limit is opened for this test.
    _, outputs, _ = run_closed_loop(gain_error, r=1.0, steps=400, u_max=1.6)
    assert outputs[-1] == pytest.approx(1.0, abs=1e-6)


def test_reaches_reference_within_two_seconds():
    _, outputs, _ = run_closed_loop(0.2, r=1.0, steps=80)
    assert abs(outputs[-1] - 1.0) < 0.02


def test_integrator_frozen_while_saturated_in_the_pushing_direction():
    # The plant needs u = 1/0.7 = 1.43 to reach Φ = 1, above u_max = 1.2: u saturates high.
    commands, _, tracker = run_closed_loop(-0.3, r=1.0, steps=200, u_max=1.2)
    assert tracker.saturated
    assert commands[-1] == 1.2
    frozen = tracker.e
    x_hat = (0.84, 0.84, 0.84)
    tracker.step(x_hat, 0.84, 1.0, KX, KE, KR)
    assert tracker.e == frozen


def test_integrator_runs_when_error_pulls_out_of_saturation():
    tracker = LqIntegralTracker(0.5, 1.2)
    tracker.e = -20.0  # drives u far above u_max
    u = tracker.step((1.1, 1.1, 1.1), 1.1, 1.0, KX, KE, KR)
    assert u == 1.2
    assert tracker.e == pytest.approx(-20.0 + 0.1)


def test_disengage_clears_integrator():
    tracker = LqIntegralTracker(0.5, 1.4)
    tracker.engage((0.77, 0.77, 0.77), 1.0, 0.77, KX, KE, KR)
    assert tracker.engaged and tracker.e != 0.0
    tracker.disengage()
    assert not tracker.engaged and tracker.e == 0.0


def test_invalid_limits_are_refused():
    with pytest.raises(ValueError, match="u_min"):
        LqIntegralTracker(1.2, 1.0)
