"""Gain design: the steady-state Kalman gain and the LQ-integral tracking gain, eqs (3.19)–(3.29).

Both come from `scipy.linalg.solve_discrete_are`. The paper's Q (Table 3-2) is indefinite; the
DARE still has a unique stabilising solution because (Ã, B̃) is stabilisable and the Hamiltonian
pencil has no unit-circle eigenvalues, so nothing here assumes Q ≥ 0. Instead every design is
checked: residual of the Riccati equation and spectral radius of the closed loop < 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from ecu_runtime.control.plant import DiscretePlant


class DesignError(ValueError):
    """A gain design that is not usable: no stabilising DARE solution, or an unstable loop."""


@dataclass(frozen=True)
class KalmanDesign:
    """Filter DARE solution H and gain Kf, eqs (3.19)–(3.20)."""

    H: np.ndarray
    Kf: np.ndarray  # shape (3,)


@dataclass(frozen=True)
class TrackerDesign:
    """Control DARE solution S on the augmented system and K = [Kx, Ke], eqs (3.21)–(3.29)."""

    A_aug: np.ndarray
    B_aug: np.ndarray
    S: np.ndarray
    Kx: np.ndarray  # shape (3,)
    Ke: float


def augment(plant: DiscretePlant) -> tuple[np.ndarray, np.ndarray]:
    """Ã = [[A, 0], [C, 1]], B̃ = [B; 0] for the integral state e(k+1) = e(k) + y(k) − r(k), (3.21)–(3.22)."""
    n = plant.A.shape[0]
    A_aug = np.block([[plant.A, np.zeros((n, 1))], [plant.C, np.ones((1, 1))]])
    B_aug = np.vstack([plant.B, np.zeros((1, 1))])
    return A_aug, B_aug


def kalman_gain(plant: DiscretePlant, W: float, V: float) -> KalmanDesign:
    """Kf = H Cᵀ (C H Cᵀ + V)⁻¹ with H from the filter DARE, eqs (3.19)–(3.20).

    The process noise enters through B (injector shot-to-shot noise), so the DARE weight is B W Bᵀ.
    This is the gain of the predict/update ("current") estimator, see `estimator.py`.
    """
    A, B, C = plant.A, plant.B, plant.C
    H = solve_discrete_are(A.T, C.T, W * (B @ B.T), np.array([[V]]))
    Kf = (H @ C.T) / (C @ H @ C.T + V).item()
    return KalmanDesign(H=H, Kf=Kf.ravel())


def lq_integral_gain(plant: DiscretePlant, Q: np.ndarray, R: float) -> TrackerDesign:
    """K = (B̃ᵀ S B̃ + R)⁻¹ B̃ᵀ S Ã with S from the control DARE, eqs (3.25)–(3.26)."""
    A_aug, B_aug = augment(plant)
    Rm = np.array([[R]])
    try:
        S = solve_discrete_are(A_aug, B_aug, np.asarray(Q, dtype=float), Rm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"control DARE has no stabilising solution: {exc}") from exc
    K = np.linalg.solve(B_aug.T @ S @ B_aug + Rm, B_aug.T @ S @ A_aug).ravel()
    closed = A_aug - B_aug @ K[np.newaxis, :]
    radius = max(abs(np.linalg.eigvals(closed)))
    if not radius < 1.0:
        raise DesignError(f"LQ-integral loop is not stable: spectral radius {radius:.4f} ≥ 1")
    return TrackerDesign(A_aug=A_aug, B_aug=B_aug, S=S, Kx=K[:3], Ke=float(K[3]))


def filter_riccati_residual(plant: DiscretePlant, design: KalmanDesign, W: float, V: float) -> float:
    """Largest entry of H − (A[H − HCᵀ(CHCᵀ+V)⁻¹CH]Aᵀ + BWBᵀ), eq (3.20); ≈ 0 for a correct H."""
    A, B, C, H = plant.A, plant.B, plant.C, design.H
    gain = H @ C.T @ np.linalg.inv(C @ H @ C.T + V)
    rhs = A @ (H - gain @ C @ H) @ A.T + W * (B @ B.T)
    return float(np.max(np.abs(H - rhs)))


def control_riccati_residual(design: TrackerDesign, Q: np.ndarray, R: float) -> float:
    """Largest entry of S − (Ãᵀ[S − SB̃(B̃ᵀSB̃+R)⁻¹B̃ᵀS]Ã + Q), eq (3.26); ≈ 0 for a correct S."""
    A, B, S = design.A_aug, design.B_aug, design.S
    inner = S - S @ B @ np.linalg.inv(B.T @ S @ B + R) @ B.T @ S
    return float(np.max(np.abs(S - (A.T @ inner @ A + np.asarray(Q)))))


def kr_printed_formula(design: TrackerDesign, R: float) -> float:
    """Kr from eqs (3.27)–(3.28) exactly as printed, with F2 = B̃R⁻¹B̃ᵀ and F3 = (I + F2 S)⁻¹.

    It is identically 0: F2 d = B̃R⁻¹(B̃ᵀd) and B̃ᵀd = 0 because the integrator row of B̃ is 0.
    So the paper's Kr = 2.2992 cannot come from this formula; the runtime takes Kr from the
    calibration (`lqg.Kr`) and reports this value beside it. See docs/control.md.
    """
    A, B, S = design.A_aug, design.B_aug, design.S
    identity = np.eye(A.shape[0])
    d = np.zeros((A.shape[0], 1))
    d[-1, 0] = -1.0
    F2 = (B @ B.T) / R
    F3 = np.linalg.inv(identity + F2 @ S)
    F1 = -np.linalg.solve(identity - A.T + A.T @ S @ F3 @ F2, A.T @ S @ F3 @ F2 @ d)
    return float(np.linalg.solve(B.T @ S @ B + R, B.T @ F1).item())


def closed_loop_eigenvalues(design: TrackerDesign) -> np.ndarray:
    """Eigenvalues of Ã − B̃K, sorted by magnitude (state feedback, estimator excluded)."""
    K = np.concatenate([design.Kx, [design.Ke]])[np.newaxis, :]
    eig = np.linalg.eigvals(design.A_aug - design.B_aug @ K)
    return eig[np.argsort(np.abs(eig))]
