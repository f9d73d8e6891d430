"""Adaptive estimation of the fuel gain α = σ_BD/σ_DS, eqs (3.12)–(3.16), and its four schemes.

The sensor sees x3 = α·z, where the regressor z is the measured fuel-to-air ratio (times σ_DS)
pushed through the same three lags as the plant, G(z) of (3.13). A normalised gradient step
minimises (x3 − α̂ z)²/(2 m_s²):

    ε(k) = (x3(k) − α̂(k−1) z(k)) / m_s²(k),   m_s² = 1 + N zᵀz              (3.16)
    α̂(k) = α̂(k−1) + Γ ε(k) z(k)  if that lies in [α_min, α_max], else α̂(k−1)   (3.15)

The projection is the paper's: a step that would leave the bounds is not taken at all (rather
than clipped). Γ depends on the scheme (Section 3.5.3, Table 3-3) and is zero during the inhibit
window after each open/closed-loop transition (the dyno's 0.6 s). The regressor filter keeps
running through the inhibit window so that z stays aligned with x3.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

from ecu_runtime.control.plant import Matrix3, Vector3, step_lags

AdapterState = tuple[float, Vector3, float, int]


class Scheme(StrEnum):
    """Which Γ applies when (Section 3.5.3)."""

    REGULAR = "regular"  # one gain, always
    SEMI_ACTIVE = "semi-active"  # adapt only during regeneration (closed loop)
    DUAL_GAIN = "dual-gain"  # one gain in open loop, another in regeneration
    SCHEDULED = "scheduled"  # gain from |λ error| by Table 3-3


@dataclass(frozen=True)
class AdaptationGains:
    """The Γ values of every scheme; `gain_for` picks the one that applies."""

    scheme: Scheme
    gain_regular: float
    gain_open_loop: float
    gain_regen: float
    schedule_lambda_error: Sequence[float]
    schedule_gain: Sequence[float]

    def gain_for(self, closed_loop: bool, lambda_error: float) -> float:
        """Γ for this sample: by scheme, loop state and, when scheduled, |λ error|."""
        if self.scheme is Scheme.REGULAR:
            return self.gain_regular
        if self.scheme is Scheme.SEMI_ACTIVE:
            return self.gain_regen if closed_loop else 0.0
        if self.scheme is Scheme.DUAL_GAIN:
            return self.gain_regen if closed_loop else self.gain_open_loop
        return scheduled_gain(self.schedule_lambda_error, self.schedule_gain, lambda_error)


def scheduled_gain(breakpoints: Sequence[float], gains: Sequence[float], lambda_error: float) -> float:
    """Table 3-3: one gain per interval [b_i, b_i+1); a value exactly at a breakpoint takes the upper one."""
    return gains[bisect_right(breakpoints, abs(lambda_error))]


class FuelGainAdapter:
    """α̂ and the regressor filter state, advanced once per 25 ms step."""

    __slots__ = (
        "_inhibit_left",
        "_regressor",
        "alpha_hat",
        "alpha_max",
        "alpha_min",
        "inhibit_steps",
        "normalisation",
        "sigma_base",
        "z",
    )

    def __init__(
        self,
        alpha_initial: float,
        alpha_min: float,
        alpha_max: float,
        normalisation: float,
        sigma_base: float,
        inhibit_after_transition_s: float,
        sample_time_s: float,
    ) -> None:
        if not alpha_min <= alpha_initial <= alpha_max:
            raise ValueError(f"alpha_initial {alpha_initial} outside [{alpha_min}, {alpha_max}]")
        self.alpha_hat = alpha_initial
        self.alpha_min = alpha_min
        self.alpha_max = alpha_max
        self.normalisation = normalisation
        self.sigma_base = sigma_base
        self.inhibit_steps = math.ceil(inhibit_after_transition_s / sample_time_s - 1e-9)
        self._inhibit_left = 0
        self._regressor: Vector3 = (0.0, 0.0, 0.0)
        self.z = 0.0

    def reset_regressor(self, fuel_air_ratio: float) -> None:
        """Start the regressor filter settled at a measured fuel/air ratio."""
        settled = self.sigma_base * fuel_air_ratio
        self._regressor = (settled, settled, settled)
        self.z = settled

    def adopt(self, old: FuelGainAdapter) -> None:
        """Continue ``old``'s estimation under new settings: α̂ clamped into the new bounds, the
        regressor (σ_DS times the filtered fuel/air ratio) rescaled to a new σ_DS, and what is
        left of the inhibit window, at most the new window."""
        self.alpha_hat = min(max(old.alpha_hat, self.alpha_min), self.alpha_max)
        scale = self.sigma_base / old.sigma_base
        r0, r1, r2 = old._regressor
        self._regressor = (r0 * scale, r1 * scale, r2 * scale)
        self.z = old.z * scale
        self._inhibit_left = min(old._inhibit_left, self.inhibit_steps)

    def state(self) -> AdapterState:
        """α̂, the regressor and the inhibit window, for `restore` (a replay's checkpoint)."""
        return self.alpha_hat, self._regressor, self.z, self._inhibit_left

    def restore(self, state: AdapterState) -> None:
        self.alpha_hat, self._regressor, self.z, self._inhibit_left = state

    def notify_transition(self) -> None:
        """An open/closed-loop transition: adaptation pauses for the inhibit window."""
        self._inhibit_left = self.inhibit_steps

    @property
    def inhibited(self) -> bool:
        return self._inhibit_left > 0

    def step(self, x3: float | None, fuel_air_prev: float, gain: float, A: Matrix3, B: Vector3) -> float:
        """Advance z(k) with the last measured fuel/air ratio, then take the gradient step (3.15)–(3.16).

        `x3` is the Φ measured by the sensor, or None when it is not valid (α̂ is then frozen).
        """
        self._regressor = step_lags(A, B, self._regressor, self.sigma_base * fuel_air_prev)
        z = self._regressor[2]
        self.z = z
        if self._inhibit_left > 0:
            self._inhibit_left -= 1
            return self.alpha_hat
        if x3 is None or gain == 0.0:
            return self.alpha_hat
        epsilon = (x3 - self.alpha_hat * z) / (1.0 + self.normalisation * z * z)
        candidate = self.alpha_hat + gain * epsilon * z
        if self.alpha_min <= candidate <= self.alpha_max:
            self.alpha_hat = candidate
        return self.alpha_hat
