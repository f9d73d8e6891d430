"""One cylinder interface for both engines: what an injection of the commanded pulse burns.

The engine model asks its cylinder once per 720° (per cylinder) for the cycle's `Burn`, given the
cycle's air charge and the latest commanded pulse, and otherwise treats gasoline and diesel alike:
the exhaust Φ goes on the delay line, the truth fields are reported. `GasolineCylinder` is the
Chapter 3 flex-fuel cylinder; the Chapter 4 diesel is `hil_sim.model.diesel_cylinder`.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

from hil_sim.model.combustion import combustion_efficiency, lean_limit_lambda
from hil_sim.model.fuel import FuelSchedule, fuel_gain, stoich_afr
from hil_sim.model.noise import NoiseStream
from hil_sim.model.ticks import NEVER, TICK_S
from hil_sim.scenario import Scenario

__all__ = ["PHI_FLOOR", "Burn", "Cylinder", "GasolineCylinder", "charge"]

PHI_FLOOR = 1e-3  # a complete misfire still leaves a finite λ for the sensor to clamp


class Burn(NamedTuple):
    """One cycle of one cylinder."""

    ethanol_percent: float
    alpha: float  # fuel gain of the fuel burned
    fuel_mg: float
    cylinder_lambda: float  # before partial burn
    efficiency: float  # burned fraction of the fuel
    exhaust_phi: float  # what the cycle's exhaust carries to the sensor location


class Cylinder(Protocol):
    window_end_tick: int
    """Tick at which the earliest burned cycle's knock-sensor window closes (`NEVER`: none is open;
    always so for a cylinder without a knock sensor)."""

    def start(self, air_g: float) -> tuple[Burn, float]:
        """The steady cycle at t = 0 with the scenario's initial λ, and the pulse (ms) held until
        the first command."""
        ...

    def inject(self, tick: int, speed_rpm: float, air_g: float, pulse_ms: float) -> Burn:
        """Burn the cycle injected at ``tick`` with ``air_g`` of air and the commanded pulse."""
        ...


def charge(stoich_afr: float, fuel_mg: float, air_g: float) -> tuple[float, float]:
    """(Φ, λ) of a cycle's charge: Φ = σ·m_fuel/m_air (3.1), λ = 1/Φ floored at `PHI_FLOOR`."""
    phi = stoich_afr * fuel_mg * 1e-3 / air_g
    return phi, 1.0 / max(phi, PHI_FLOOR)


class GasolineCylinder:
    """Gasoline/ethanol from the fuel schedule, shot-to-shot injector noise, partial burn past the
    lean limit (which ethanol extends)."""

    window_end_tick = NEVER

    def __init__(self, scenario: Scenario, injector_noise: NoiseStream) -> None:
        self._injector, self._combustion = scenario.injector, scenario.combustion
        self._fuel = FuelSchedule(scenario.fuel.initial_ethanol_percent, scenario.fuel.segments)
        self._noise = injector_noise

    def start(self, air_g: float) -> tuple[Burn, float]:
        inj = self._injector
        ethanol = self._fuel.ethanol_percent(0.0)
        fuel_mg = air_g * 1000.0 / (stoich_afr(ethanol) * inj.initial_lambda)
        efficiency = self._burned(inj.initial_lambda, ethanol)
        burn = Burn(
            ethanol,
            fuel_gain(ethanol),
            fuel_mg,
            inj.initial_lambda,
            efficiency,
            max(efficiency / inj.initial_lambda, PHI_FLOOR),
        )
        return burn, inj.dead_time_ms + fuel_mg / inj.static_flow_g_per_s

    def inject(self, tick: int, speed_rpm: float, air_g: float, pulse_ms: float) -> Burn:
        inj = self._injector
        ethanol = self._fuel.ethanol_percent(tick * TICK_S)
        noise = 1.0 + inj.shot_noise * self._noise.take()
        fuel_mg = max(max(pulse_ms - inj.dead_time_ms, 0.0) * inj.static_flow_g_per_s * noise, 0.0)
        phi, cylinder_lambda = charge(stoich_afr(ethanol), fuel_mg, air_g)
        efficiency = self._burned(cylinder_lambda, ethanol)
        exhaust_phi = max(efficiency * phi, PHI_FLOOR)
        return Burn(ethanol, fuel_gain(ethanol), fuel_mg, cylinder_lambda, efficiency, exhaust_phi)

    def _burned(self, cylinder_lambda: float, ethanol_percent: float) -> float:
        c = self._combustion
        limit = lean_limit_lambda(ethanol_percent, c.lean_limit_lambda, c.lean_limit_lambda_e85)
        return combustion_efficiency(cylinder_lambda, limit, c.burn_falloff_lambda)
