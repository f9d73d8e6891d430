"""Robust stability of the paper's loop, Section 3.5.2: fuel-gain and speed polytopes, placed poles."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.analysis.closed_loop import ClosedLoopForm, closed_loop, delta_range
from ecu_runtime.analysis.rate_polytope import rate_polytope
from ecu_runtime.analysis.robust import (
    EstimatorPoleForm,
    LmiResult,
    PlacedGains,
    check,
    fuel_gain_polytope,
    pole_placement_gains,
    spectral_radii,
    speed_fuel_polytope,
)
from ecu_runtime.control.design import KalmanDesign, TrackerDesign, augment, kalman_gain, lq_integral_gain
from ecu_runtime.control.plant import DiscretePlant, TimeConstants, discretise

Q_PAPER = np.array(
    [[1, 0.012, 0.012, 0.012], [0.012, 1, 0.012, 9.6], [0.012, 0.012, 250, 60], [0.012, 9.6, 60, 2.6]]
)
SIGMA_GASOLINE, SIGMA_E85 = 14.6, 9.7
ESTIMATOR_POLES, CONTROLLER_POLES = (0.90, 0.89, 0.88), (0.94, 0.86, 0.85, 0.84)  # (3.63), (3.64)

Design = tuple[DiscretePlant, KalmanDesign, TrackerDesign]


@pytest.fixture(scope="module")
def paper() -> Design:
    plant = discretise(TimeConstants(0.08, 0.06, 0.2), 0.025)
    return plant, kalman_gain(plant, 1.0, 0.0005), lq_integral_gain(plant, Q_PAPER, 100.0)


def _speed_polytope(paper: Design, form: ClosedLoopForm) -> tuple[np.ndarray, ...]:
    _, kalman, tracker = paper
    return speed_fuel_polytope(
        tau1_ref_s=0.08,
        tau2_ref_s=0.06,
        tau3_s=0.2,
        reference_speed_rpm=1500.0,
        speed_min_rpm=600.0,
        speed_max_rpm=5500.0,
        sample_time_s=0.025,
        Kf=kalman.Kf,
        Kx=tracker.Kx,
        Ke=tracker.Ke,
        sigma_base=SIGMA_GASOLINE,
        sigma_blend=SIGMA_E85,
        form=form,
    )


def _assert_certificate(vertices: tuple[np.ndarray, ...], result: LmiResult) -> None:
    """(3.55), (3.56) and P_i ≻ 0 rebuilt here from the equations, plus the Lyapunov decrease."""
    assert result.feasible and result.P is not None and result.Omega is not None
    P, Om = result.P, result.Omega
    for p in P:
        np.testing.assert_allclose(p, p.T, atol=1e-12)
        assert np.linalg.eigvalsh(p).min() > 0.0
    poly = rate_polytope(len(vertices), result.rate_bound)

    def mix(weights: np.ndarray, mats: tuple[np.ndarray, ...]) -> np.ndarray:
        return sum(w * m for w, m in zip(weights, mats, strict=True))

    f, h = poly.f, poly.h
    for j in range(poly.n_vertices):
        Aj, Oj, Pj, Pn = mix(f[j], vertices), mix(f[j], Om), mix(f[j], P), mix(f[j] + h[j], P)
        lmi_355 = np.block([[Pn, Aj @ Oj], [Oj.T @ Aj.T, Oj + Oj.T - Pj]])
        assert np.linalg.eigvalsh((lmi_355 + lmi_355.T) / 2).min() > 0.0
        assert np.linalg.eigvalsh(Pn - Aj @ Pj @ Aj.T).min() > 0.0  # its Schur consequence
        for l in range(j + 1, poly.n_vertices):  # noqa: E741 (the paper's index)
            Al, Ol, Pl, Pln = mix(f[l], vertices), mix(f[l], Om), mix(f[l], P), mix(f[l] + h[l], P)
            cross = Aj @ Ol + Al @ Oj
            theta = Oj + Oj.T + Ol + Ol.T - Pj - Pl
            lmi_356 = np.block([[Pn + Pln, cross], [cross.T, theta]])
            assert np.linalg.eigvalsh((lmi_356 + lmi_356.T) / 2).min() > 0.0


@pytest.mark.parametrize("form", ["predict-update", "printed"])
def test_paper_gains_fuel_polytope_feasible_at_b_one(paper: Design, form: ClosedLoopForm) -> None:
    vertices = fuel_gain_polytope(*paper, SIGMA_GASOLINE, SIGMA_E85, form=form)
    assert np.all(spectral_radii(vertices) < 0.93)
    result = check(vertices, 1.0)
    assert result.status.startswith("optimal") and result.verified_margin > 1e-3
    _assert_certificate(vertices, result)


def test_paper_certificate_holds_between_the_vertices(paper: Design) -> None:
    """P(β+Δβ) ≻ A(β) P(β) A(β)ᵀ at random (β, Δβ), i.e. any δ(k) → δ(k+1) in [δ_min, δ_max]."""
    vertices = fuel_gain_polytope(*paper, SIGMA_GASOLINE, SIGMA_E85)
    result = check(vertices, 1.0)
    assert result.P is not None
    rng = np.random.default_rng(3)
    for beta, beta_next in rng.uniform(size=(200, 2)):
        A = beta * vertices[0] + (1 - beta) * vertices[1]
        P = beta * result.P[0] + (1 - beta) * result.P[1]
        P_next = beta_next * result.P[0] + (1 - beta_next) * result.P[1]
        assert np.linalg.eigvalsh(P_next - A @ P @ A.T).min() > 0.0


def test_destabilised_gains_are_reported_infeasible(paper: Design) -> None:
    plant, kalman, tracker = paper
    hot = PlacedGains(Kf=kalman.Kf, Kx=20.0 * tracker.Kx, Ke=20.0 * tracker.Ke)
    vertices = fuel_gain_polytope(plant, kalman, hot, SIGMA_GASOLINE, SIGMA_E85)
    assert np.all(spectral_radii(vertices) > 1.0)
    for b in (0.0, 1.0):
        result = check(vertices, b)
        assert not result.feasible and result.P is None


def test_one_unstable_vertex_is_enough_to_fail(paper: Design) -> None:
    plant, kalman, tracker = paper
    loop = closed_loop(plant, kalman.Kf, tracker.Kx, tracker.Ke)
    vertices = (loop.at(delta_range(SIGMA_GASOLINE, SIGMA_E85)[0]), loop.at(7.0))  # plant gain ×8
    radii = spectral_radii(vertices)
    assert radii[0] < 1.0 < radii[1]
    assert not check(vertices, 0.0).feasible


def test_speed_polytope_vertices(paper: Design) -> None:
    _, kalman, tracker = paper
    vertices = _speed_polytope(paper, "predict-update")
    delta_min, delta_max = delta_range(SIGMA_GASOLINE, SIGMA_E85)
    slow = discretise(TimeConstants(0.08 * 1500 / 600, 0.06 * 1500 / 600, 0.2), 0.025)
    fast = discretise(TimeConstants(0.08 * 1500 / 5500, 0.06 * 1500 / 5500, 0.2), 0.025)
    expected = [
        closed_loop(p, kalman.Kf, tracker.Kx, tracker.Ke).at(d)
        for p in (slow, fast)
        for d in (delta_min, delta_max)
    ]
    for got, want in zip(vertices, expected, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-14)
    assert np.all(spectral_radii(vertices) < 1.0)


@pytest.mark.slow
def test_speed_polytope_predict_update_feasible_at_b_one(paper: Design) -> None:
    """The paper's P3–P6 claim (600–5500 rpm × δ, b = 1) holds for the runtime's estimator."""
    vertices = _speed_polytope(paper, "predict-update")
    result = check(vertices, 1.0)
    assert result.n_lmis == 16 + 120
    _assert_certificate(vertices, result)


@pytest.mark.slow
def test_speed_polytope_printed_form_fails_at_b_one_with_stable_vertices(paper: Design) -> None:
    """Every vertex is stable and b = 0 passes, but fast variation is not certified: not just a ρ test."""
    vertices = _speed_polytope(paper, "printed")
    assert np.all(spectral_radii(vertices) < 1.0)
    assert check(vertices, 0.0).feasible
    result = check(vertices, 1.0)
    assert not result.feasible and result.margin < 1e-8


@pytest.mark.parametrize("estimator_form", ["predictor", "current"])
def test_pole_placement_places_the_poles(paper: Design, estimator_form: EstimatorPoleForm) -> None:
    plant = paper[0]
    gains = pole_placement_gains(plant, ESTIMATOR_POLES, CONTROLLER_POLES, estimator_form)
    A, C = plant.A, plant.C
    observer = A - np.outer(gains.Kf, C) if estimator_form == "predictor" else A - np.outer(gains.Kf, C @ A)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(observer).real), sorted(ESTIMATOR_POLES), atol=1e-9)
    A_aug, B_aug = augment(plant)
    feedback = A_aug - B_aug @ np.r_[gains.Kx, gains.Ke][np.newaxis, :]
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(feedback).real), sorted(CONTROLLER_POLES), atol=1e-9)


@pytest.mark.parametrize(
    ("estimator_form", "form"),
    [
        ("predictor", "predict-update"),
        ("predictor", "predictor"),
        ("current", "predict-update"),
        ("current", "printed"),
        ("current", "predictor"),
    ],
)
def test_pole_placed_gains_lose_frozen_stability(
    paper: Design, estimator_form: EstimatorPoleForm, form: ClosedLoopForm
) -> None:
    """Section 3.5.2 claims infeasible for b ≥ 0.72; these readings already fail at b = 0 (ρ > 1)."""
    plant = paper[0]
    gains = pole_placement_gains(plant, ESTIMATOR_POLES, CONTROLLER_POLES, estimator_form)
    vertices = fuel_gain_polytope(plant, gains, gains, SIGMA_GASOLINE, SIGMA_E85, form=form)
    assert np.max(spectral_radii(vertices)) > 1.0


def test_pole_placed_printed_reading_is_feasible_at_b_one(paper: Design) -> None:
    """eig(A − Kf C) placed, printed loop (3.35): feasible even at b = 1, so 0.72 is not reproduced.

    A vertex has ρ ≈ 0.9985 and cond(P_i) ≈ 3e5 in raw coordinates: the raw margin is only a few
    1e-7, the balanced one ≈ 1e-4 (same decision).
    """
    plant = paper[0]
    gains = pole_placement_gains(plant, ESTIMATOR_POLES, CONTROLLER_POLES, "predictor")
    vertices = fuel_gain_polytope(plant, gains, gains, SIGMA_GASOLINE, SIGMA_E85, form="printed")
    assert 0.998 < np.max(spectral_radii(vertices)) < 1.0
    raw = check(vertices, 1.0, balance=False)
    assert raw.feasible and raw.verified_margin < 1e-6
    result = check(vertices, 1.0)
    assert result.verified_margin > 1e-5
    _assert_certificate(vertices, result)
