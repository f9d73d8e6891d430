"""The 7-state closed loop x_CL = (x, x̂, e) of Section 3.4, A_CL = A0 + δ ΔA, eqs (3.32)–(3.37).

δ is the plant-gain error of the fuel estimate (3.8)/(3.39): the plant applies u(1 + δ) while the
controller believes it applies u. With r = 0 (3.38) and u = −Kx x̂ − Ke e (3.31):

    x(k+1)  = A x + B u (1 + δ)                                        (3.32)
    x̂(k+1)  = Ex x + Ex̂ x̂ + G0 u + δ Gδ u       (estimator, per form)
    e(k+1)  = e + C x                                                  (3.21)

Every estimator form below is linear in (x, x̂, u) and affine in δ, so one assembly serves all:

- "predict-update" (default, the runtime's `StateEstimator`): x̄ = A x̂ + B u (the estimator does
  not know δ), x̂(k+1) = x̄ + Kf (C x(k+1) − C x̄). Ex = KfCA, Ex̂ = (I − KfC)A, G0 = B, Gδ = KfCB.
- "printed", eq (3.33) as printed: x̂(k+1) = A x̂ + Kf[C x(k+1) − C x̂] + B u (1 + δ), which gives
  (3.35)–(3.36) exactly. Ex = KfCA, Ex̂ = A − KfC, G0 = Gδ = B + KfCB.
- "predictor" (for pole-placed gains, Section 3.5.2): x̂(k+1) = A x̂ + B u + Kf (C x − C x̂).
  Ex = KfC, Ex̂ = A − KfC, G0 = B, Gδ = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from ecu_runtime.control.plant import DiscretePlant

ClosedLoopForm = Literal["predict-update", "printed", "predictor"]
FORMS: tuple[ClosedLoopForm, ...] = get_args(ClosedLoopForm)


@dataclass(frozen=True)
class ClosedLoop:
    """A_CL(δ) = A0 + δ ΔA of eq (3.37), state order (x1, x2, x3, x̂1, x̂2, x̂3, e)."""

    A0: np.ndarray  # (3.35) for the printed form
    A_delta: np.ndarray  # ΔA, (3.36) for the printed form
    form: ClosedLoopForm

    def at(self, delta: float) -> np.ndarray:
        """A_CL at one value of δ; δ_min and δ_max give the polytope vertices (3.41)–(3.42)."""
        return self.A0 + delta * self.A_delta


def _estimator_terms(
    plant: DiscretePlant, Kf: np.ndarray, form: ClosedLoopForm
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Ex, Ex̂, G0, Gδ) of x̂(k+1) = Ex x + Ex̂ x̂ + (G0 + δ Gδ) u for each form (module docstring)."""
    A, B, C = plant.A, plant.B, plant.C
    KfC = Kf @ C
    if form == "predict-update":
        return KfC @ A, (np.eye(A.shape[0]) - KfC) @ A, B, KfC @ B
    if form == "printed":
        gain = B + KfC @ B
        return KfC @ A, A - KfC, gain, gain
    if form == "predictor":
        return KfC, A - KfC, B, np.zeros_like(B)
    raise ValueError(f"unknown closed-loop form {form!r}; expected one of {FORMS}")


def closed_loop(
    plant: DiscretePlant,
    Kf: np.ndarray,
    Kx: np.ndarray,
    Ke: float,
    form: ClosedLoopForm = "predict-update",
) -> ClosedLoop:
    """A0 and ΔA of eqs (3.35)–(3.37) for one estimator form, fixed gains Kf, Kx, Ke."""
    A, B, C = plant.A, plant.B, plant.C
    n = A.shape[0]
    Kf_col = np.asarray(Kf, dtype=float).reshape(n, 1)
    K_x = np.asarray(Kx, dtype=float).reshape(1, n)
    K_e = np.array([[float(Ke)]])
    Ex, Exhat, G0, Gdelta = _estimator_terms(plant, Kf_col, form)
    zero_x = np.zeros((n, n))
    A0 = np.block(
        [
            [A, -B @ K_x, -B @ K_e],
            [Ex, Exhat - G0 @ K_x, -G0 @ K_e],
            [C, np.zeros((1, n)), np.ones((1, 1))],
        ]
    )
    A_delta = np.block(
        [
            [zero_x, -B @ K_x, -B @ K_e],
            [zero_x, -Gdelta @ K_x, -Gdelta @ K_e],
            [np.zeros((1, 2 * n + 1))],
        ]
    )
    return ClosedLoop(A0=A0, A_delta=A_delta, form=form)


def delta_range(sigma_base: float, sigma_blend: float, air_error: float = 0.0) -> tuple[float, float]:
    """[δ_min, δ_max] of eq (3.40), read from the definition (3.39) δ = ṁ_air α / (ṁ_air,meas α̂) − 1.

    α and α̂ both lie between σ_BD/σ_DS and 1, so α/α̂ spans [ρ, 1/ρ] with ρ = min of σ_BD/σ_DS and
    its inverse; the air ratio ṁ_air/ṁ_air,meas spans [1 − ε_air, 1 + ε_air]. Hence
    δ_min = (1 − ε_air) σ_BD/σ_DS − 1 = ((1 − ε_air) σ_BD − σ_DS)/σ_DS and
    δ_max = (1 + ε_air) σ_DS/σ_BD − 1 = ((1 + ε_air) σ_DS − σ_BD)/σ_BD (for σ_BD < σ_DS).
    """
    if sigma_base <= 0 or sigma_blend <= 0:
        raise ValueError(f"stoichiometric AFRs must be > 0, got {sigma_base}, {sigma_blend}")
    if not 0.0 <= air_error < 1.0:
        raise ValueError(f"air_error must be in [0, 1), got {air_error}")
    ratio = min(sigma_blend / sigma_base, sigma_base / sigma_blend)
    return (1.0 - air_error) * ratio - 1.0, (1.0 + air_error) / ratio - 1.0
