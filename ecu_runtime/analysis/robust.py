"""High-level robust-stability checks of Section 3.4–3.5.2, from primitives (gains, σ, τ, speeds).

- `fuel_gain_polytope`: the two vertices A_CL(δ_min), A_CL(δ_max) of (3.41)–(3.42).
- `speed_fuel_polytope`: the four vertices A_CL(N, δ) of Figure 3-5, fixed gains, τ1 and τ2 scaled
  with speed (3.60)–(3.61). A_CL is not affine in N (the ZOH is not), so the convex hull of the four
  vertices is the paper's modelling choice, not a proven cover of A_CL(N, δ) for every N in between.
- `check`, `max_rate_bound`: the LMI test (3.55)–(3.56) and the largest feasible rate bound b.
- `spectral_radii`: frozen-vertex sanity check; (3.55) at g^j = (e_i, 0) requires A_i P_i A_iᵀ ≺ P_i,
  so any vertex with ρ(A_i) ≥ 1 makes the test infeasible.
- `pole_placement_gains`: the redesigned gains (3.63)–(3.64) of Section 3.5.2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from scipy.signal import place_poles

from ecu_runtime.analysis.closed_loop import ClosedLoopForm, closed_loop, delta_range
from ecu_runtime.analysis.lmi import LmiResult, RateBoundSearch, check, max_rate_bound
from ecu_runtime.control.design import augment
from ecu_runtime.control.plant import DiscretePlant, discretise, scale_with_speed

__all__ = [
    "EstimatorPoleForm",
    "LmiResult",
    "PlacedGains",
    "RateBoundSearch",
    "check",
    "fuel_gain_polytope",
    "max_rate_bound",
    "pole_placement_gains",
    "spectral_radii",
    "speed_fuel_polytope",
]

EstimatorPoleForm = Literal["predictor", "current"]


class EstimatorGain(Protocol):
    """Anything carrying an estimator gain Kf (`KalmanDesign`, `PlacedGains`)."""

    @property
    def Kf(self) -> np.ndarray: ...  # noqa: N802 (the paper's name)


class FeedbackGain(Protocol):
    """Anything carrying K = [Kx, Ke] (`TrackerDesign`, `PlacedGains`)."""

    @property
    def Kx(self) -> np.ndarray: ...  # noqa: N802

    @property
    def Ke(self) -> float: ...  # noqa: N802


@dataclass(frozen=True)
class PlacedGains:
    """Kf, Kx, Ke from pole placement instead of the DAREs, Section 3.5.2."""

    Kf: np.ndarray  # shape (3,)
    Kx: np.ndarray  # shape (3,)
    Ke: float


def fuel_gain_polytope(
    plant: DiscretePlant,
    kalman: EstimatorGain,
    tracker: FeedbackGain,
    sigma_base: float,
    sigma_blend: float,
    air_error: float = 0.0,
    form: ClosedLoopForm = "predict-update",
) -> tuple[np.ndarray, np.ndarray]:
    """(A_1, A_2) = A0 + δ_min ΔA, A0 + δ_max ΔA, eqs (3.40)–(3.42)."""
    loop = closed_loop(plant, kalman.Kf, tracker.Kx, tracker.Ke, form)
    delta_min, delta_max = delta_range(sigma_base, sigma_blend, air_error)
    return loop.at(delta_min), loop.at(delta_max)


def speed_fuel_polytope(
    tau1_ref_s: float,
    tau2_ref_s: float,
    tau3_s: float,
    reference_speed_rpm: float,
    speed_min_rpm: float,
    speed_max_rpm: float,
    sample_time_s: float,
    Kf: np.ndarray,
    Kx: np.ndarray,
    Ke: float,
    sigma_base: float,
    sigma_blend: float,
    air_error: float = 0.0,
    form: ClosedLoopForm = "predict-update",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A_CL at (N_min, δ_min), (N_min, δ_max), (N_max, δ_min), (N_max, δ_max), Figure 3-5.

    The gains stay those designed at the reference speed; only the plant (A, B) moves with N.
    """
    if not 0 < speed_min_rpm < speed_max_rpm:
        raise ValueError(f"need 0 < speed_min < speed_max, got {speed_min_rpm}, {speed_max_rpm}")
    delta_min, delta_max = delta_range(sigma_base, sigma_blend, air_error)
    corners = []
    for speed in (speed_min_rpm, speed_max_rpm):
        taus = scale_with_speed(tau1_ref_s, tau2_ref_s, tau3_s, speed, reference_speed_rpm)
        loop = closed_loop(discretise(taus, sample_time_s), Kf, Kx, Ke, form)
        corners += [loop.at(delta_min), loop.at(delta_max)]
    return corners[0], corners[1], corners[2], corners[3]


def spectral_radii(vertices: Sequence[np.ndarray]) -> np.ndarray:
    """ρ(A_i) at each vertex; all < 1 is necessary (not sufficient) for a feasible LMI test."""
    return np.array([float(np.max(np.abs(np.linalg.eigvals(A)))) for A in vertices])


def pole_placement_gains(
    plant: DiscretePlant,
    estimator_poles: Sequence[float],
    controller_poles: Sequence[float],
    estimator_form: EstimatorPoleForm,
) -> PlacedGains:
    """Gains with prescribed poles, (3.63)–(3.64); the paper does not say which estimator is meant.

    Controller: eig(Ã − B̃K) = `controller_poles`, K = [Kx, Ke], on the augmented system (3.22).
    Estimator: "predictor" places eig(A − Kf C) (x̂(k+1) = A x̂ + B u + Kf(y(k) − C x̂), e.g.
    Matlab's place(A', C', p)'); "current" places eig((I − Kf C) A) = eig(A − Kf CA), the error
    dynamics of the predict/update estimator the runtime uses.
    """
    A, C = plant.A, plant.C
    if estimator_form == "predictor":
        output = C
    elif estimator_form == "current":
        output = C @ A
    else:
        raise ValueError(f"unknown estimator form {estimator_form!r}; expected 'predictor' or 'current'")
    Kf = place_poles(A.T, output.T, np.asarray(estimator_poles, dtype=float)).gain_matrix.ravel()
    A_aug, B_aug = augment(plant)
    K = place_poles(A_aug, B_aug, np.asarray(controller_poles, dtype=float)).gain_matrix.ravel()
    n = A.shape[0]
    return PlacedGains(Kf=Kf, Kx=K[:n], Ke=float(K[n]))
