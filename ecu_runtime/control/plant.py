"""The 3-state exhaust/sensor model of the dissertation's Chapter 3 and its discretisation.

The Φ command u passes three first-order lags in series before the oxygen sensor sees it:
transport delay (τ1), exhaust-manifold filling (τ2) and the sensor itself (τ3), eqs (3.4)–(3.9).
τ1 and τ2 scale inversely with engine speed, eqs (3.60)–(3.61); τ3 does not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

N_STATES = 3

Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]


@dataclass(frozen=True)
class TimeConstants:
    """τ1, τ2, τ3 in seconds at one engine speed."""

    tau1_s: float
    tau2_s: float
    tau3_s: float


@dataclass(frozen=True)
class DiscretePlant:
    """x(k+1) = A x(k) + B u(k), y(k) = C x(k), sampled with a zero-order hold, eq (3.10)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    sample_time_s: float


def scale_with_speed(
    tau1_ref_s: float, tau2_ref_s: float, tau3_s: float, speed_rpm: float, reference_speed_rpm: float
) -> TimeConstants:
    """Time constants at `speed_rpm` from those at the reference speed, eqs (3.60)–(3.61)."""
    if speed_rpm <= 0:
        raise ValueError(f"engine speed must be > 0 rpm, got {speed_rpm}")
    ratio = reference_speed_rpm / speed_rpm
    return TimeConstants(tau1_ref_s * ratio, tau2_ref_s * ratio, tau3_s)


def continuous_model(taus: TimeConstants) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ac, Bc, Cc) of eq (3.9): three unit-gain first-order lags in series."""
    a1, a2, a3 = 1.0 / taus.tau1_s, 1.0 / taus.tau2_s, 1.0 / taus.tau3_s
    Ac = np.array([[-a1, 0.0, 0.0], [a2, -a2, 0.0], [0.0, a3, -a3]])
    Bc = np.array([[a1], [0.0], [0.0]])
    Cc = np.array([[0.0, 0.0, 1.0]])
    return Ac, Bc, Cc


def discretise(taus: TimeConstants, sample_time_s: float) -> DiscretePlant:
    """Zero-order-hold discretisation at `sample_time_s` (the paper's T = 0.025 s), eq (3.10).

    A and B are blocks of the exponential of the augmented matrix [[Ac, Bc], [0, 0]]·T, built and
    exponentiated exactly as scipy.signal.cont2discrete(method="zoh") does (the same bits, tested):
    importing scipy.signal took 0.3-0.5 s of every `ecu-runtime run` start. scipy.linalg is
    imported here, by the designs that use it, not by every importer of the control types.
    """
    from scipy.linalg import expm  # noqa: PLC0415

    Ac, Bc, Cc = continuous_model(taus)
    n, m = Ac.shape[0], Bc.shape[1]
    augmented = np.vstack((np.hstack((Ac, Bc)), np.zeros((m, n + m))))
    exponential = expm(sample_time_s * augmented)[:n, :]
    return DiscretePlant(A=exponential[:, :n], B=exponential[:, n:], C=Cc, sample_time_s=sample_time_s)


def vector3(values: Sequence[float]) -> Vector3:
    """The first three entries (of a numpy vector, a table row's slice) as the fixed-length tuple
    of floats the per-step arithmetic takes."""
    return (values[0], values[1], values[2])


def matrix3(rows: Sequence[Sequence[float]]) -> Matrix3:
    """A 3×3 matrix (numpy or nested sequences) as three `vector3` rows."""
    return (vector3(rows[0]), vector3(rows[1]), vector3(rows[2]))


def step_lags(A: Matrix3, B: Vector3, x: Vector3, u: float) -> Vector3:
    """x(k+1) = A x(k) + B u(k) in plain floats: on three states a numpy call costs more than the
    arithmetic, and this runs twice in every 25 ms step (estimator and α regressor)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    x0, x1, x2 = x
    b0, b1, b2 = B
    return (
        a00 * x0 + a01 * x1 + a02 * x2 + b0 * u,
        a10 * x0 + a11 * x1 + a12 * x2 + b1 * u,
        a20 * x0 + a21 * x1 + a22 * x2 + b2 * u,
    )
