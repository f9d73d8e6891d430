"""Steady-state Kalman estimator of the 3-state exhaust/sensor model, predict/update form.

Eq (3.18) as printed, x̂(k+1) = A x̂(k) + B u(k) + Kf[y(k+1) − C x̂(k)], mixes the prediction with
the old estimate; the Kf of (3.19) belongs to the standard "current estimator" (NOTES.md):

    predict  x̄(k) = A x̂(k−1) + B u(k−1)
    update   x̂(k) = x̄(k) + Kf (y(k) − C x̄(k))

With no valid measurement the update is skipped and the estimate coasts on the model.
"""

from __future__ import annotations

import numpy as np


class StateEstimator:
    """Holds x̂ between 25 ms steps; A, B and Kf are passed in per step (speed scheduled)."""

    __slots__ = ("_prediction", "x_hat")

    def __init__(self) -> None:
        self.x_hat = np.zeros(3)
        self._prediction = np.zeros(3)

    def reset(self, phi: float) -> None:
        """Start at the steady state of a measured Φ: all three lags settled at it."""
        self.x_hat[:] = phi

    def step(
        self, y: float | None, u_prev: float, A: np.ndarray, B: np.ndarray, Kf: np.ndarray
    ) -> np.ndarray:
        """Advance one sample with the last applied Φ command and this sample's measured Φ (or None)."""
        prediction = np.dot(A, self.x_hat, out=self._prediction)
        prediction += B * u_prev
        if y is None:
            self.x_hat[:] = prediction
        else:
            innovation = y - prediction[2]
            np.add(prediction, Kf * innovation, out=self.x_hat)
        return self.x_hat

    @property
    def phi_sensor(self) -> float:
        """x̂3: the Φ the oxygen sensor is estimated to read, filtered."""
        return float(self.x_hat[2])
