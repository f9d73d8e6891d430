"""Heat release: Wiebe functions for the pilot, the premixed and the diffusion burn of the main injection.

Wiebe: x(θ) = 1 − exp(−a ((θ − θ_0)/Δθ)^(m+1)), a = 6.908 (99.9 % burned at θ_0 + Δθ); the double
Wiebe of Miyamoto et al. (1985, SAE 850107) splits the main injection into a fast premixed part
(m ≈ 2) and a slower mixing-controlled diffusion part (m ≈ 1), both starting at ignition.

The premixed share is the part of the injected fuel that has mixed to a combustible mixture by the
start of combustion: a fuel parcel injected at t mixes with a first-order time τ_mix, so it is
ready with probability 1 − exp(−(t_SOC − t)/τ_mix); averaged over a rectangular injection this gives
``premixed_fraction``. A long ignition delay (the optical engine without pilot) leaves most of the
fuel premixed; a main injection into the hot gas of a burned pilot ignites almost at once and burns
mostly by diffusion, the reason a pilot quietens diesel combustion.

Biodiesel burns faster (Section 4.4: B100 "starts combustion earlier, but it also burns much
faster"). Its higher cetane number speeds the premixed burn, whose duration follows the ignition
delay (``combustion``); its fuel-bound oxygen, the usual explanation for a faster mixing-controlled
burn, shortens the diffusion burn: its duration is divided by 1 + k·w_O with w_O the blend's
oxygen mass fraction (``burn_rate_factor``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["WIEBE_EFFICIENCY", "burn_rate_factor", "premixed_fraction", "wiebe_fraction"]

WIEBE_EFFICIENCY = 6.908  # −ln(0.001)


def wiebe_fraction(crank_deg: np.ndarray, start_deg: float, duration_deg: float, shape: float) -> np.ndarray:
    """Burned fraction x(θ) of one Wiebe function, 0 before ``start_deg``."""
    progress = np.clip((crank_deg - start_deg) / duration_deg, 0.0, None)
    return -np.expm1(-WIEBE_EFFICIENCY * progress ** (shape + 1.0))


def premixed_fraction(delay_ms: float, injection_ms: float, mixing_time_ms: float) -> float:
    """Share of an injection mixed by ignition, ``delay_ms`` after its start, for a rectangular rate.

    Fuel injected after ignition is not premixed. Mean of 1 − exp(−age/τ) over the parcels
    injected before ignition, times their share of the injection.
    """
    if delay_ms <= 0.0:
        return 0.0
    if injection_ms <= 0.0:
        return -math.expm1(-delay_ms / mixing_time_ms)
    injected_ms = min(injection_ms, delay_ms)
    youngest_age = delay_ms - injected_ms
    oldest_age = delay_ms
    mean_unmixed = (
        mixing_time_ms
        * (math.exp(-youngest_age / mixing_time_ms) - math.exp(-oldest_age / mixing_time_ms))
        / injected_ms
    )
    return (injected_ms / injection_ms) * (1.0 - mean_unmixed)


def burn_rate_factor(oxygen_mass_fraction: float, oxygen_sensitivity: float) -> float:
    """How much faster than diesel a blend burns: 1 + k·w_O."""
    return 1.0 + oxygen_sensitivity * oxygen_mass_fraction
