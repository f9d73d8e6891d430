"""Predict/update Kalman estimator: convergence, coasting, and the covariance its gain promises."""

from __future__ import annotations

import numpy as np

from ecu_runtime.control.design import kalman_gain
from ecu_runtime.control.estimator import StateEstimator
from ecu_runtime.control.plant import TimeConstants, discretise, matrix3, vector3
from tests.conftest import TruePlant

PLANT = discretise(TimeConstants(0.08, 0.06, 0.2), 0.025)
KALMAN = kalman_gain(PLANT, 1.0, 0.0005)
B = PLANT.B.ravel()
# The estimator's per-step arguments: plain-float tuples, as the gain table hands them over.
STEP_MODEL = (matrix3(PLANT.A), vector3(B), vector3(KALMAN.Kf))


def test_converges_to_true_state_without_noise():
    plant = TruePlant(0.08, 0.06, 0.2, 0.025, phi0=0.9)
    estimator = StateEstimator()
    estimator.reset(0.6)
    u_prev = 0.6
    for k in range(200):
        estimator.step(plant.phi_sensor, u_prev, *STEP_MODEL)
        state_now = plant.x.copy()
        u_prev = 0.77 + 0.1 * np.sin(0.05 * k)
        plant.advance(u_prev)
    np.testing.assert_allclose(estimator.x_hat, state_now, atol=1e-9)


def test_coasts_on_model_without_measurement():
    estimator = StateEstimator()
    estimator.reset(0.8)
    before = np.array(estimator.x_hat)
    estimator.step(None, 0.9, *STEP_MODEL)
    np.testing.assert_allclose(estimator.x_hat, PLANT.A @ before + B * 0.9)


def test_error_covariance_matches_the_riccati_solution():
    """With the noise the gain was designed for, the x3 error variance is the posterior one.

    The printed form (3.18) would not reach it; this pins the predict/update form.
    """
    rng = np.random.default_rng(7)
    W, V = 1.0, 0.0005
    x = np.zeros(3)
    estimator = StateEstimator()
    errors = []
    u_prev = 0.0
    for k in range(60000):
        u = 0.0
        x = PLANT.A @ x + B * (u_prev + rng.normal(0.0, np.sqrt(W)))
        y = x[2] + rng.normal(0.0, np.sqrt(V))
        estimator.step(y, u_prev, *STEP_MODEL)
        u_prev = u
        if k > 1000:
            errors.append(x[2] - estimator.x_hat[2])
    H, C = KALMAN.H, PLANT.C
    posterior = H - H @ C.T @ C @ H / (C @ H @ C.T + V).item()
    assert abs(np.var(errors) / posterior[2, 2] - 1.0) < 0.05
