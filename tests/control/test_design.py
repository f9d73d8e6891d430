"""Gain design against the paper's printed gains and against an independent computation."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.control.design import (
    DesignError,
    augment,
    closed_loop_eigenvalues,
    control_riccati_residual,
    filter_riccati_residual,
    kalman_gain,
    kr_printed_formula,
    lq_integral_gain,
)
from ecu_runtime.control.plant import TimeConstants, discretise, scale_with_speed
from tests.conftest import PAPER_Q, zoh_by_expm

PAPER_TAUS = TimeConstants(0.08, 0.06, 0.2)


def iterate_filter_riccati(A, B, C, W, V, steps=20000):
    """Riccati recursion run to its fixed point: independent of scipy's DARE solver."""
    H = np.eye(3)
    for _ in range(steps):
        gain = H @ C.T / (C @ H @ C.T + V)
        H_next = A @ (H - gain @ C @ H) @ A.T + W * np.outer(B, B)
        if np.max(np.abs(H_next - H)) < 1e-15:
            break
        H = H_next
    return (H @ C.T / (C @ H @ C.T + V)).ravel()


def iterate_control_riccati(A_aug, B_aug, Q, R, steps=20000):
    S = np.array(Q, dtype=float)
    for _ in range(steps):
        K = np.linalg.solve(B_aug.T @ S @ B_aug + R, B_aug.T @ S @ A_aug)
        S_next = A_aug.T @ S @ (A_aug - B_aug @ K) + Q
        if np.max(np.abs(S_next - S)) < 1e-10:
            break
        S = S_next
    return np.linalg.solve(B_aug.T @ S @ B_aug + R, B_aug.T @ S @ A_aug).ravel()


def test_paper_gains_to_four_decimals():
    plant = discretise(PAPER_TAUS, 0.025)
    kalman = kalman_gain(plant, 1.0, 0.0005)
    tracker = lq_integral_gain(plant, PAPER_Q, 100.0)
    np.testing.assert_array_equal(np.round(tracker.Kx, 4), [0.3426, 0.2944, 1.1345])
    assert round(tracker.Ke, 4) == 0.1526
    # (3.57) prints 0.6467 for the last entry: a digit swap (docs/paper-notes.md, T2).
    np.testing.assert_array_equal(np.round(kalman.Kf, 4), [4.0543, 3.2287, 0.6476])


def test_zoh_matches_matrix_exponential():
    plant = discretise(PAPER_TAUS, 0.025)
    A, B = zoh_by_expm(0.08, 0.06, 0.2, 0.025)
    np.testing.assert_allclose(plant.A, A, atol=1e-14)
    np.testing.assert_allclose(plant.B.ravel(), B, atol=1e-14)


@pytest.mark.parametrize(("tau3", "V"), [(0.3, 0.0005), (0.2, 0.002), (0.25, 0.0001)])
def test_gains_match_independent_riccati_iteration(tau3, V):
    plant = discretise(TimeConstants(0.08, 0.06, tau3), 0.025)
    kalman = kalman_gain(plant, 1.0, V)
    tracker = lq_integral_gain(plant, PAPER_Q, 100.0)
    A, B = zoh_by_expm(0.08, 0.06, tau3, 0.025)
    C = np.array([[0.0, 0.0, 1.0]])
    np.testing.assert_allclose(kalman.Kf, iterate_filter_riccati(A, B, C, 1.0, V), rtol=1e-8)
    A_aug = np.block([[A, np.zeros((3, 1))], [C, np.ones((1, 1))]])
    B_aug = np.append(B, 0.0)[:, None]
    K = iterate_control_riccati(A_aug, B_aug, PAPER_Q, 100.0)
    np.testing.assert_allclose(np.append(tracker.Kx, tracker.Ke), K, rtol=1e-6)


def test_riccati_residuals_vanish():
    plant = discretise(PAPER_TAUS, 0.025)
    assert filter_riccati_residual(plant, kalman_gain(plant, 1.0, 0.0005), 1.0, 0.0005) < 1e-12
    assert control_riccati_residual(lq_integral_gain(plant, PAPER_Q, 100.0), PAPER_Q, 100.0) < 1e-8


def test_indefinite_q_still_gives_stabilising_design():
    assert np.min(np.linalg.eigvalsh(PAPER_Q)) < -16
    tracker = lq_integral_gain(discretise(PAPER_TAUS, 0.025), PAPER_Q, 100.0)
    np.testing.assert_allclose(
        np.abs(closed_loop_eigenvalues(tracker)), [0.6593, 0.7276, 0.8914, 0.8914], atol=1e-4
    )


def test_design_without_stabilising_solution_is_refused():
    with pytest.raises(DesignError):
        lq_integral_gain(discretise(PAPER_TAUS, 0.025), -1000.0 * np.eye(4), 100.0)


def test_augmented_system_has_integrator_row():
    A_aug, B_aug = augment(discretise(PAPER_TAUS, 0.025))
    np.testing.assert_array_equal(A_aug[3], [0.0, 0.0, 1.0, 1.0])
    assert B_aug[3, 0] == 0.0


def test_kr_formula_as_printed_is_zero():
    for tau3 in (0.2, 0.3):
        tracker = lq_integral_gain(discretise(TimeConstants(0.08, 0.06, tau3), 0.025), PAPER_Q, 100.0)
        assert kr_printed_formula(tracker, 100.0) == pytest.approx(0.0, abs=1e-12)


def test_transport_and_manifold_lags_scale_inversely_with_speed():
    taus = scale_with_speed(0.08, 0.06, 0.2, 3000.0, 1500.0)
    assert (taus.tau1_s, taus.tau2_s, taus.tau3_s) == pytest.approx((0.04, 0.03, 0.2))
    with pytest.raises(ValueError, match="speed"):
        scale_with_speed(0.08, 0.06, 0.2, 0.0, 1500.0)
