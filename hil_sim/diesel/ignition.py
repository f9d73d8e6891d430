"""Ignition delay of the paper's (4.1) form and the start of combustion under changing cylinder conditions.

(4.1), after Wolfer: τ_id = A p^(−n) exp(E_a / (R_u T)). Exponents and activation energy from the
DI-diesel correlation of Assanis et al. (2003, J. Eng. Gas Turbines Power 125, 450–457):
τ_id [ms] = A φ^(−0.2) p[bar]^(−1.02) exp(2100 K / T). The cetane dependence is that of
Hardenberg and Hase (1979, SAE 790493), whose apparent activation energy is E_a = 618 840/(CN + 25)
J/mol: E_a/R_u here scales as 1/(CN + 25), equal to Assanis's 2100 K at the reference CN 46
(No. 2 diesel). So canola biodiesel (CN 55) ignites ≈ 25 % sooner at 850 K, B50 ≈ 14 %.

The prefactor A is the paper's calibration parameter: Assanis's 2.4 is for a metal engine; the
optical engine of Chapter 4 (cold walls, quartz piston) ignites much later (Fig. 4-3: 0.5 ms at
12° BTDC, first flame near 2° ATDC at 1500 rpm), see ``CombustionParameters``.

Pressure and temperature change during the delay, so the start of combustion is where the
Livengood–Wu integral ∫ dt / τ_id(p(t), T(t)) from the start of injection reaches 1.
"""

from __future__ import annotations

import numpy as np

__all__ = ["activation_temperature_k", "ignition_delay_ms", "livengood_wu_crossing"]

REFERENCE_CETANE_NUMBER = 46.0
REFERENCE_ACTIVATION_TEMPERATURE_K = 2100.0  # Assanis et al. (2003), E_a/R_u
PRESSURE_EXPONENT = 1.02  # n of (4.1), Assanis et al. (2003)
EQUIVALENCE_RATIO_EXPONENT = -0.2


def activation_temperature_k(cetane_number: float) -> float:
    """E_a/R_u ∝ 1/(CN + 25) (Hardenberg–Hase), 2100 K at CN 46."""
    return REFERENCE_ACTIVATION_TEMPERATURE_K * (REFERENCE_CETANE_NUMBER + 25.0) / (cetane_number + 25.0)


def ignition_delay_ms(
    pressure_bar: np.ndarray | float,
    temperature_k: np.ndarray | float,
    cetane_number: float,
    equivalence_ratio: float,
    prefactor_ms: float,
) -> np.ndarray:
    """(4.1): τ_id = A φ^−0.2 p^−1.02 exp(E_a(CN)/(R_u T)), in ms (p in bar, T in K)."""
    pressure = np.asarray(pressure_bar, dtype=float)
    temperature = np.asarray(temperature_k, dtype=float)
    scale = prefactor_ms * equivalence_ratio**EQUIVALENCE_RATIO_EXPONENT
    return (
        scale
        * pressure ** (-PRESSURE_EXPONENT)
        * np.exp(activation_temperature_k(cetane_number) / temperature)
    )


def livengood_wu_crossing(
    crank_deg: np.ndarray, delay_ms: np.ndarray, step_ms: float, start_deg: float
) -> float | None:
    """Crank angle where ∫_start dt/τ_id reaches 1 (linear within the grid step), or None if it never does.

    ``delay_ms`` is τ_id on the uniform grid ``crank_deg`` (step ``step_ms`` in time).
    """
    first = int(np.searchsorted(crank_deg, start_deg, side="right"))
    if first >= crank_deg.size:
        return None
    # the partial step from start_deg to the first grid point, then whole steps
    step_deg = crank_deg[1] - crank_deg[0]
    lead = (crank_deg[first] - start_deg) / step_deg * step_ms / delay_ms[first]
    progress = lead + np.cumsum(step_ms / delay_ms[first + 1 :])
    if lead >= 1.0:
        return start_deg + (crank_deg[first] - start_deg) / lead
    index = int(np.searchsorted(progress, 1.0))
    if index >= progress.size:
        return None
    before = lead if index == 0 else progress[index - 1]
    fraction = (1.0 - before) / (progress[index] - before)
    return float(crank_deg[first + index] + fraction * step_deg)
