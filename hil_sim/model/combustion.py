"""Air charge and combustion of the virtual engine: what the controller's Φ-in, Φ-out model leaves out.

Air (speed-density with a volumetric efficiency): ṁ_air = ρ · V_d · η_v · N/120, η_v = load ·
η_v,full(N), the full-load curve peaking at 3500 rpm. Fuel to Φ (3.1): Φ = σ_fuel · m_fuel / m_air
per cycle. Past the lean limit the flame no longer consumes all the fuel; the unburned fuel
leaves its oxygen in the exhaust, so a λ sensor reads η·Φ: leaner than the cylinder was.
"""

from __future__ import annotations

import math

__all__ = [
    "REFERENCE_SPEED_RPM",
    "air_mass_flow_g_per_s",
    "combustion_efficiency",
    "lean_limit_lambda",
    "volumetric_efficiency",
]

REFERENCE_SPEED_RPM = 1500.0  # Table 3-1; τ1 and τ2 of the paper are given here and scale with 1/N
_PEAK_VE_SPEED_RPM = 3500.0
_VE_DROP_AT_3000_RPM_OFF_PEAK = 0.10


def volumetric_efficiency(speed_rpm: float, load: float, full_load: float) -> float:
    """η_v relative to ambient density: the load fraction of a full-load curve peaking at 3500 rpm."""
    off_peak = (speed_rpm - _PEAK_VE_SPEED_RPM) / 3000.0
    return load * full_load * (1.0 - _VE_DROP_AT_3000_RPM_OFF_PEAK * off_peak * off_peak)


def air_mass_flow_g_per_s(
    speed_rpm: float, load: float, displacement_l: float, density_kg_per_m3: float, full_load_ve: float
) -> float:
    """ṁ_air = ρ · V_d · η_v · N/120 (four-stroke: one intake per cylinder every two revolutions)."""
    # kg/m³ · L = g
    charge_g = density_kg_per_m3 * displacement_l * volumetric_efficiency(speed_rpm, load, full_load_ve)
    return charge_g * speed_rpm / 120.0


def lean_limit_lambda(ethanol_percent: float, gasoline_limit: float, e85_limit: float) -> float:
    """Lean limit, extended linearly with ethanol (faster laminar flame speed)."""
    return gasoline_limit + (e85_limit - gasoline_limit) * ethanol_percent / 85.0


def combustion_efficiency(cylinder_lambda: float, lean_limit: float, falloff: float) -> float:
    """Burned fraction of the fuel: 1 up to the lean limit, then a smooth (C¹) Gaussian fall-off."""
    if cylinder_lambda <= lean_limit:
        return 1.0
    excess = (cylinder_lambda - lean_limit) / falloff
    return math.exp(-excess * excess)
