"""Fuel properties and the fuel-line blend dynamics: the ethanol content reaching the injector.

Stoichiometry (Chen 2012, eqs 3.1-3.2): a blend's stoichiometric AFR is the mass-weighted mean of
its components', so σ is linear in the ethanol mass fraction, here anchored at gasoline (14.6) and
E85 (9.7); α = σ/σ_DS.

Transitions are the constant-flow solutions of a fuel-line model, evaluated in closed form:

* ``step``: the rail changes at once (the paper's simulations, Fig. 3-6).
* ``slow-fast-slow``: stable (piston-like) displacement of gasoline by the more viscous E85
  through n well-mixed line volumes in series; the outlet follows the gamma(n) CDF, an S-curve
  (dyno, Fig. 3-10: ~700 s, the fast middle carrying ~40 % of the change).
* ``two-phase``: gasoline displacing E85 is viscously unstable (the less viscous fluid fingers
  through), so part of the flow reaches the rail through a short path (gamma(2), done at
  ``fast_duration_s``) while the rest washes out a stagnant volume exponentially (Fig. 3-14:
  0.67→0.83 in 25 s, then ~600 s).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from typing import Protocol

from hil_sim.model.transitions import complete_at, gamma_cdf, two_phase_fit
from hil_sim.scenario import FuelSegment, SlowFastSlowSegment, TwoPhaseSegment

__all__ = [
    "E85_ETHANOL_PERCENT",
    "STOICH_AFR_E85",
    "STOICH_AFR_GASOLINE",
    "FuelSchedule",
    "fuel_gain",
    "stoich_afr",
    "transition_curve",
]

STOICH_AFR_GASOLINE = 14.6  # σ_DS, Table 3-1
STOICH_AFR_E85 = 9.7  # σ_BD, Table 3-1
E85_ETHANOL_PERCENT = 85.0
_FAST_STAGES = 2


def stoich_afr(ethanol_percent: float) -> float:
    """σ of a gasoline/ethanol blend, linear in ethanol content through gasoline and E85."""
    return (
        STOICH_AFR_GASOLINE + (STOICH_AFR_E85 - STOICH_AFR_GASOLINE) * ethanol_percent / E85_ETHANOL_PERCENT
    )


def fuel_gain(ethanol_percent: float) -> float:
    """α = σ_BD/σ_DS (3.2): 1 for gasoline, 0.664 for E85."""
    return stoich_afr(ethanol_percent) / STOICH_AFR_GASOLINE


class _Curve(Protocol):
    def __call__(self, elapsed_s: float) -> float:
        """Fraction of the segment's change done ``elapsed_s`` after its start."""
        ...


def _step(elapsed_s: float) -> float:
    return 1.0


def _slow_fast_slow(segment: SlowFastSlowSegment) -> _Curve:
    stages, scale = segment.stages, segment.duration_s / complete_at(segment.stages)
    return lambda elapsed_s: min(gamma_cdf(stages, elapsed_s / scale), 1.0)


def _two_phase(segment: TwoPhaseSegment) -> _Curve:
    share, tau = two_phase_fit(segment.fast_fraction, segment.fast_duration_s, segment.duration_s)
    fast_scale = segment.fast_duration_s / complete_at(_FAST_STAGES)
    return lambda elapsed_s: (
        share * gamma_cdf(_FAST_STAGES, elapsed_s / fast_scale)
        + (1.0 - share) * (1.0 - math.exp(-elapsed_s / tau))
    )


def transition_curve(segment: FuelSegment) -> _Curve:
    """The progress curve of one segment, its constants computed once."""
    if segment.kind == "slow-fast-slow":
        return _slow_fast_slow(segment)
    if segment.kind == "two-phase":
        return _two_phase(segment)
    return _step


class FuelSchedule:
    """Ethanol content of the injected fuel as a function of time, from a scenario's segments."""

    def __init__(self, initial_ethanol_percent: float, segments: Sequence[FuelSegment]) -> None:
        self._initial = initial_ethanol_percent
        self._starts = [segment.start_s for segment in segments]
        self._levels: list[tuple[float, float, _Curve]] = []
        level = initial_ethanol_percent
        for segment in segments:
            self._levels.append((level, segment.to_ethanol_percent, transition_curve(segment)))
            level = segment.to_ethanol_percent

    def ethanol_percent(self, t_s: float) -> float:
        """Ethanol content of the fuel injected at ``t_s``."""
        index = bisect_right(self._starts, t_s) - 1
        if index < 0:
            return self._initial
        start, end, curve = self._levels[index]
        return start + (end - start) * curve(t_s - self._starts[index])
