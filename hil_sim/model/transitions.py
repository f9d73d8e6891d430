"""Fuel-line transition curves in closed form: pure functions of numbers, no scenario types.

``hil_sim.scenario`` checks a two-phase segment with `two_phase_fit` when it validates a file, and
``hil_sim.model.fuel`` builds a schedule from validated segments; keeping the math here lets both
import it without importing each other.
"""

from __future__ import annotations

import math

from scipy.special import gammaincinv

__all__ = ["COMPLETE", "complete_at", "gamma_cdf", "two_phase_fit"]

COMPLETE = 0.99  # a transition's duration is the time to 99 % of its change


def gamma_cdf(stages: int, x: float) -> float:
    """Step response of ``stages`` equal first-order volumes in series at normalised time x."""
    if x <= 0.0:
        return 0.0
    term = total = 1.0
    for k in range(1, stages):
        term *= x / k
        total += term
    return 1.0 - math.exp(-x) * total


def complete_at(stages: int) -> float:
    """Normalised time at which ``stages`` volumes have passed COMPLETE of a step."""
    return float(gammaincinv(stages, COMPLETE))


def two_phase_fit(fast_fraction: float, fast_duration_s: float, duration_s: float) -> tuple[float, float]:
    """Share of the fast path and the washout time constant (s) that meet the segment's timings.

    Solves  p·F₂(T_f) + (1-p)(1 - e^(-T_f/τ)) = fast_fraction  and  (1-p)·e^(-D/τ) = 1 - COMPLETE
    by fixed-point iteration on τ; raises ValueError when no share in (0, 1) fits.
    """
    tau = duration_s / math.log((1.0 - fast_fraction) / (1.0 - COMPLETE))
    share = 0.0
    for _ in range(100):
        slow_at_fast = 1.0 - math.exp(-fast_duration_s / tau)
        share = (fast_fraction - slow_at_fast) / (COMPLETE - slow_at_fast)  # fast path: COMPLETE at T_f
        if not 0.0 < share < COMPLETE:
            raise ValueError(
                f"a slow washout reaching 99 % at {duration_s} s already passes {slow_at_fast:.3f} of the "
                f"change at {fast_duration_s} s; the fast fraction must lie above that"
            )
        tau = duration_s / math.log((1.0 - share) / (1.0 - COMPLETE))
    return share, tau
