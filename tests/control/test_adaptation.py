"""α adaptation (3.12)–(3.16): convergence, the paper's projection, the schemes and the inhibit window."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.control.adaptation import AdaptationGains, FuelGainAdapter, Scheme, scheduled_gain
from ecu_runtime.control.plant import TimeConstants, discretise, matrix3, vector3
from tests.conftest import TruePlant

PLANT = discretise(TimeConstants(0.08, 0.06, 0.2), 0.025)
A, B = matrix3(PLANT.A), vector3(PLANT.B.ravel())
SIGMA = 14.6
BREAKPOINTS = (0.01, 0.02, 0.03, 0.04, 0.05)
SCHEDULE = (1e-4, 2.5e-4, 5e-4, 6.2e-3, 0.0125, 0.0125)


def adapter(alpha_min=0.6, alpha_max=1.1, inhibit_s=0.6, alpha0=1.0):
    return FuelGainAdapter(alpha0, alpha_min, alpha_max, 0.01, SIGMA, inhibit_s, 0.025)


def run_open_loop(adapt, alphas, gain=0.015):
    """Open-loop fuelling for Φ = 1/1.3 through a noise-free plant whose fuel gain follows `alphas`."""
    fuel_air = (1 / 1.3) / (adapt.alpha_hat * SIGMA)
    plant = TruePlant(0.08, 0.06, 0.2, 0.025, phi0=alphas[0] * SIGMA * fuel_air)
    adapt.reset_regressor(fuel_air)
    history = []
    for alpha in alphas:
        history.append(adapt.step(plant.phi_sensor, fuel_air, gain, A, B))
        fuel_air = (1 / 1.3) / (adapt.alpha_hat * SIGMA)
        plant.advance(alpha * SIGMA * fuel_air)
    return np.array(history)


def test_converges_after_step_changes_of_alpha():
    steps = 800  # 20 s per fuel
    alphas = np.concatenate([np.full(steps, 0.664), np.full(steps, 0.83), np.full(steps, 1.0)])
    history = run_open_loop(adapter(), alphas)
    for end, alpha in zip((steps, 2 * steps, 3 * steps), (0.664, 0.83, 1.0), strict=True):
        assert history[end - 1] == pytest.approx(alpha, rel=1e-3)


def test_estimate_never_leaves_bounds_when_truth_is_outside():
    history = run_open_loop(adapter(alpha_min=0.7), np.full(2000, 0.55))
    assert history.min() >= 0.7
    assert history[-1] == pytest.approx(0.7, abs=0.01)


def test_step_that_would_leave_bounds_is_not_taken():
    adapt = adapter(alpha_min=0.6, alpha_max=1.0, alpha0=1.0)
    adapt.reset_regressor(1.0 / SIGMA)
    # x3 far above α̂·z: the gradient step would go past alpha_max, so α̂ stays exactly.
    assert adapt.step(5.0, 1.0 / SIGMA, 0.5, A, B) == 1.0


def test_frozen_without_measurement_or_gain():
    adapt = adapter()
    adapt.reset_regressor(0.05)
    assert adapt.step(None, 0.05, 0.015, A, B) == 1.0
    assert adapt.step(0.5, 0.05, 0.0, A, B) == 1.0


def test_inhibit_window_holds_alpha_for_the_calibrated_time():
    adapt = adapter(inhibit_s=0.6)
    adapt.reset_regressor(0.05)
    adapt.notify_transition()
    held = [adapt.step(0.5, 0.05, 0.015, A, B) for _ in range(24)]  # 0.6 s / 25 ms
    assert held == [1.0] * 24
    assert adapt.step(0.5, 0.05, 0.015, A, B) != 1.0


def test_regressor_keeps_running_through_inhibit():
    inhibited, free = adapter(), adapter()
    for a in (inhibited, free):
        a.reset_regressor(0.05)
    inhibited.notify_transition()
    for _ in range(5):
        inhibited.step(0.5, 0.06, 0.0, A, B)
        free.step(0.5, 0.06, 0.0, A, B)
    assert inhibited.z == free.z


@pytest.mark.parametrize(
    ("error", "gain"),
    [
        (0.0, 1e-4),
        (0.005, 1e-4),
        (0.01, 2.5e-4),
        (0.015, 2.5e-4),
        (0.02, 5e-4),
        (0.03, 6.2e-3),
        (0.0399, 6.2e-3),
        (0.04, 0.0125),
        (0.05, 0.0125),
        (0.3, 0.0125),
        (-0.025, 5e-4),
    ],
)
def test_schedule_at_and_between_breakpoints(error, gain):
    assert scheduled_gain(BREAKPOINTS, SCHEDULE, error) == gain


def gains(scheme):
    return AdaptationGains(Scheme(scheme), 0.015, 0.005, 0.02, BREAKPOINTS, SCHEDULE)


@pytest.mark.parametrize(
    ("scheme", "open_loop", "closed_loop"),
    [("regular", 0.015, 0.015), ("semi-active", 0.0, 0.02), ("dual-gain", 0.005, 0.02)],
)
def test_scheme_picks_gain_by_loop_state(scheme, open_loop, closed_loop):
    assert gains(scheme).gain_for(closed_loop=False, lambda_error=0.1) == open_loop
    assert gains(scheme).gain_for(closed_loop=True, lambda_error=0.1) == closed_loop


def test_scheduled_scheme_uses_lambda_error_in_both_loop_states():
    assert gains("scheduled").gain_for(closed_loop=False, lambda_error=0.015) == 2.5e-4
    assert gains("scheduled").gain_for(closed_loop=True, lambda_error=0.045) == 0.0125


def test_initial_alpha_outside_bounds_is_refused():
    with pytest.raises(ValueError, match="alpha_initial"):
        adapter(alpha0=1.2)
