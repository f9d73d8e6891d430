"""The 7-state closed loop A_CL = A0 + δ ΔA, eqs (3.32)–(3.37), and the δ range (3.40)."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.analysis.closed_loop import FORMS, ClosedLoopForm, closed_loop, delta_range
from ecu_runtime.control.design import augment, kalman_gain, lq_integral_gain
from ecu_runtime.control.plant import DiscretePlant, TimeConstants, discretise

Q_PAPER = np.array(
    [[1, 0.012, 0.012, 0.012], [0.012, 1, 0.012, 9.6], [0.012, 0.012, 250, 60], [0.012, 9.6, 60, 2.6]]
)


@pytest.fixture(scope="module")
def design() -> tuple[DiscretePlant, np.ndarray, np.ndarray, float]:
    plant = discretise(TimeConstants(0.08, 0.06, 0.2), 0.025)
    tracker = lq_integral_gain(plant, Q_PAPER, 100.0)
    return plant, kalman_gain(plant, 1.0, 0.0005).Kf, tracker.Kx, tracker.Ke


def _estimate(
    form: ClosedLoopForm,
    plant: DiscretePlant,
    Kf: np.ndarray,
    x: np.ndarray,
    x_next: np.ndarray,
    x_hat: np.ndarray,
    u: float,
    delta: float,
) -> np.ndarray:
    """One estimator step written out from its defining recursion (not from the matrices)."""
    A, B, C = plant.A, plant.B.ravel(), plant.C.ravel()
    if form == "predict-update":
        prior = A @ x_hat + B * u
        return prior + Kf * (C @ x_next - C @ prior)
    if form == "printed":  # (3.33) exactly
        return A @ x_hat + Kf * (C @ x_next - C @ x_hat) + B * u * (1 + delta)
    return A @ x_hat + B * u + Kf * (C @ x - C @ x_hat)  # predictor


@pytest.mark.parametrize("form", FORMS)
def test_matrix_form_equals_the_step_by_step_recursion(form: ClosedLoopForm, design) -> None:
    plant, Kf, Kx, Ke = design
    loop = closed_loop(plant, Kf, Kx, Ke, form)
    rng = np.random.default_rng(7)
    x, x_hat, e = rng.normal(size=3), rng.normal(size=3), float(rng.normal())
    stacked = np.r_[x, x_hat, e]
    A, B, C = plant.A, plant.B.ravel(), plant.C.ravel()
    for delta in rng.uniform(-0.6, 0.8, size=50):  # δ(k) varies arbitrarily between steps
        u = -Kx @ x_hat - Ke * e  # (3.31), r = 0
        x_next = A @ x + B * u * (1 + delta)  # (3.32)
        x_hat = _estimate(form, plant, Kf, x, x_next, x_hat, u, delta)
        e = e + C @ x  # (3.21)
        x = x_next
        stacked = loop.at(delta) @ stacked
        np.testing.assert_allclose(stacked, np.r_[x, x_hat, e], rtol=1e-10, atol=1e-12)


def test_printed_form_is_eqs_3_35_and_3_36(design) -> None:
    plant, Kf, Kx, Ke = design
    A, B, C = plant.A, plant.B, plant.C
    Kf, Kx, Ke = Kf.reshape(3, 1), Kx.reshape(1, 3), np.array([[Ke]])
    G = B + Kf @ C @ B
    A0 = np.block(
        [
            [A, -B @ Kx, -B @ Ke],
            [Kf @ C @ A, A - Kf @ C - G @ Kx, -G @ Ke],
            [C, np.zeros((1, 3)), np.ones((1, 1))],
        ]
    )
    dA = np.block(
        [[np.zeros((3, 3)), -B @ Kx, -B @ Ke], [np.zeros((3, 3)), -G @ Kx, -G @ Ke], [np.zeros((1, 7))]]
    )
    loop = closed_loop(plant, Kf.ravel(), Kx.ravel(), Ke.item(), "printed")
    np.testing.assert_allclose(loop.A0, A0, atol=1e-15)
    np.testing.assert_allclose(loop.A_delta, dA, atol=1e-15)


def test_predict_update_estimator_row(design) -> None:
    plant, Kf, Kx, Ke = design
    A, B, C = plant.A, plant.B, plant.C
    Kf, Kx = Kf.reshape(3, 1), Kx.reshape(1, 3)
    loop = closed_loop(plant, Kf.ravel(), Kx.ravel(), Ke)  # default form
    assert loop.form == "predict-update"
    row = np.hstack([Kf @ C @ A, (np.eye(3) - Kf @ C) @ A - B @ Kx, -B * Ke])
    drow = np.hstack([np.zeros((3, 3)), -Kf @ C @ B @ Kx, -Kf @ C @ B * Ke])
    np.testing.assert_allclose(loop.A0[3:6], row, atol=1e-15)
    np.testing.assert_allclose(loop.A_delta[3:6], drow, atol=1e-15)


def test_predict_update_at_zero_delta_separates_controller_and_estimator_poles(design) -> None:
    plant, Kf, Kx, Ke = design
    A_aug, B_aug = augment(plant)
    controller = np.linalg.eigvals(A_aug - B_aug @ np.r_[Kx, Ke][np.newaxis, :])
    estimator = np.linalg.eigvals((np.eye(3) - np.outer(Kf, plant.C)) @ plant.A)
    loop = np.linalg.eigvals(closed_loop(plant, Kf, Kx, Ke).at(0.0))
    expected = np.r_[controller, estimator]
    np.testing.assert_allclose(np.sort_complex(loop), np.sort_complex(expected), atol=1e-9)


def test_delta_range_gasoline_e85() -> None:
    low, high = delta_range(14.6, 9.7)
    assert low == pytest.approx(9.7 / 14.6 - 1) and low == pytest.approx(-0.3356, abs=1e-4)
    assert high == pytest.approx(14.6 / 9.7 - 1) and high == pytest.approx(0.5052, abs=1e-4)
    assert delta_range(9.7, 14.6) == pytest.approx((low, high))


def test_delta_range_air_error_widens_per_definition_3_39() -> None:
    low, high = delta_range(14.6, 9.7, air_error=0.03)
    assert low == pytest.approx((0.97 * 9.7 - 14.6) / 14.6)
    assert high == pytest.approx((1.03 * 14.6 - 9.7) / 9.7)
    assert low < delta_range(14.6, 9.7)[0] and high > delta_range(14.6, 9.7)[1]


@pytest.mark.parametrize(("sigmas", "air"), [((14.6, 0.0), 0.0), ((14.6, 9.7), 1.0), ((14.6, 9.7), -0.1)])
def test_delta_range_rejects_bad_inputs(sigmas: tuple[float, float], air: float) -> None:
    with pytest.raises(ValueError):
        delta_range(*sigmas, air_error=air)


def test_unknown_form_is_rejected(design) -> None:
    plant, Kf, Kx, Ke = design
    with pytest.raises(ValueError, match="unknown closed-loop form"):
        closed_loop(plant, Kf, Kx, Ke, "current")  # type: ignore[arg-type]
