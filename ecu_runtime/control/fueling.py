"""From the Φ command to fuel per injection and injector pulse width, eq (3.3).

    ṁ_fuel = ṁ_air,measured · u / (α̂ σ_DS)                                     (3.3)

A four-stroke cylinder injects once per two revolutions, so each injection carries
ṁ_fuel / (cylinders · N/120). The pulse is the injector dead time plus mass over static flow
(mg ÷ g/s = ms), clamped to the injector's pulse range; when it clamps, the fuel and the Φ that
are actually delivered are reported so the estimator and the regressor see what was applied.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class InjectorModel:
    static_flow_g_per_s: float
    dead_time_ms: float
    min_pulse_ms: float
    max_pulse_ms: float
    cylinders: int


@dataclass(init=False)
class FuelCommand:
    """What one 25 ms step sends: the applied values after the injector's pulse limits."""

    fuel_mg: float
    pulse_ms: float
    phi_applied: float
    fuel_air_ratio: float  # measured fuel mass flow over measured air mass flow
    saturated: bool

    def __init__(
        self, fuel_mg: float, pulse_ms: float, phi_applied: float, fuel_air_ratio: float, saturated: bool
    ) -> None:
        self.fuel_mg = fuel_mg
        self.pulse_ms = pulse_ms
        self.phi_applied = phi_applied
        self.fuel_air_ratio = fuel_air_ratio
        self.saturated = saturated


def injections_per_second(speed_rpm: float, cylinders: int) -> float:
    """Four-stroke: each cylinder injects once every two revolutions."""
    return cylinders * speed_rpm / 120.0


def fuel_command(
    u: float,
    alpha_hat: float,
    sigma_base: float,
    air_g_per_s: float,
    speed_rpm: float,
    injector: InjectorModel,
) -> FuelCommand:
    """Fuel mass per injection and pulse width for Φ command `u` (3.3), limited by the injector.

    Needs a running engine with measured air: the caller decides what to do without one.
    """
    if not (air_g_per_s > 0.0 and speed_rpm > 0.0 and alpha_hat > 0.0):
        raise ValueError(f"fuel needs air > 0, speed > 0, α̂ > 0; got {air_g_per_s}, {speed_rpm}, {alpha_hat}")
    fuel_air_cmd = u / (alpha_hat * sigma_base)
    per_second = injections_per_second(speed_rpm, injector.cylinders)
    fuel_mg_cmd = air_g_per_s * fuel_air_cmd * 1000.0 / per_second
    pulse_cmd = injector.dead_time_ms + fuel_mg_cmd / injector.static_flow_g_per_s
    pulse = min(max(pulse_cmd, injector.min_pulse_ms), injector.max_pulse_ms)
    if pulse == pulse_cmd:
        return FuelCommand(fuel_mg_cmd, pulse, u, fuel_air_cmd, saturated=False)
    fuel_mg = max(pulse - injector.dead_time_ms, 0.0) * injector.static_flow_g_per_s
    fuel_air = fuel_mg * per_second / (1000.0 * air_g_per_s)
    return FuelCommand(fuel_mg, pulse, fuel_air * alpha_hat * sigma_base, fuel_air, saturated=True)


def ethanol_content_percent(alpha_hat: float, alpha_blend: float, blend_ethanol_percent: float) -> float:
    """Ethanol content from α̂, linear between gasoline (α = 1, E0) and the calibrated heaviest blend.

    A mixture's stoichiometric AFR is the mass-weighted mean of its components', so α is linear in
    the ethanol mass fraction; anchoring at the blend's nominal content (E85) gives the percentage.
    """
    return blend_ethanol_percent * (1.0 - alpha_hat) / (1.0 - alpha_blend)
