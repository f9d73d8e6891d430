"""Steady-state Kalman estimator of the 3-state exhaust/sensor model, predict/update form.

Eq (3.18) as printed, x̂(k+1) = A x̂(k) + B u(k) + Kf[y(k+1) − C x̂(k)], mixes the prediction with
the old estimate; the Kf of (3.19) belongs to the standard "current estimator" (docs/paper-notes.md, T1):

    predict  x̄(k) = A x̂(k−1) + B u(k−1)
    update   x̂(k) = x̄(k) + Kf (y(k) − C x̄(k))

With no valid measurement the update is skipped and the estimate coasts on the model.
"""

from __future__ import annotations

from ecu_runtime.control.plant import Matrix3, Vector3, step_lags


class StateEstimator:
    """Holds x̂ between 25 ms steps; A, B and Kf are passed in per step (speed scheduled)."""

    __slots__ = ("x_hat",)

    def __init__(self) -> None:
        self.x_hat: Vector3 = (0.0, 0.0, 0.0)

    def reset(self, phi: float) -> None:
        """Start at the steady state of a measured Φ: all three lags settled at it."""
        self.x_hat = (phi, phi, phi)

    def step(self, y: float | None, u_prev: float, A: Matrix3, B: Vector3, Kf: Vector3) -> Vector3:
        """Advance one sample with the last applied Φ command and this sample's measured Φ (or None)."""
        prediction = step_lags(A, B, self.x_hat, u_prev)
        if y is None:
            self.x_hat = prediction
        else:
            p0, p1, p2 = prediction
            k0, k1, k2 = Kf
            innovation = y - p2
            self.x_hat = (p0 + k0 * innovation, p1 + k1 * innovation, p2 + k2 * innovation)
        return self.x_hat

    @property
    def phi_sensor(self) -> float:
        """x̂3: the Φ the oxygen sensor is estimated to read, filtered."""
        return self.x_hat[2]
