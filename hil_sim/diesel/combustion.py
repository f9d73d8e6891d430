"""One closed cycle of the DI diesel: injection, ignition, heat release and cylinder pressure.

Order of a cycle (θ from BDC at −180° to BDC at +180°, valves treated as closed, 0.1° steps):

1. motored trace (no fuel) from the intake state, with γ(T) and the Woschni wall loss;
2. delivered fuel per injection, from the pulse and the rail-to-cylinder pressure difference;
3. pilot ignition: the Livengood–Wu integral of (4.1) on the motored trace;
4. main ignition: the same integral on the trace with the pilot burning, or sooner, once the main
   spray meets the pilot flame and has passed its physical delay (break-up, evaporation: 0.35 ms).
   Lit at once, the main burns mostly by diffusion (``heat_release.premixed_fraction``);
5. heat release: a premixed Wiebe lasting a fixed multiple of τ_id at its start (the premixed
   charge autoignites on the chemical time scale, so higher-cetane fuel and hotter gas burn it
   faster; the over-lean pilot burns slower, 1.4 τ_id against 0.7) and a diffusion Wiebe whose
   duration the blend's oxygen shortens (``heat_release.burn_rate_factor``); cycle-to-cycle
   variation of delay, durations, mixing, fuel mass and charge temperature;
6. the fired trace.

The defaults are engineering values. Two constants matter most for the phasing and were checked
against the paper's *pressure* data, never against its knock figures: the ignition prefactor
A = 6 ms (chosen so that B0 with 0.5 ms at 13° BTDC, 1500 rpm, reaches MFB75 near Table 4-2's
9.9° ATDC) and the oxygen sensitivity 3 (with it B100 reaches MFB75 ≈ 4.5° before B0 there,
Table 4-2: 4.6°).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil_sim.diesel.cylinder import GAS_CONSTANT_J_PER_KG_K, CylinderGrid, CylinderTrace, solve_pressure
from hil_sim.diesel.fuel import FuelProperties
from hil_sim.diesel.heat_release import burn_rate_factor, premixed_fraction, wiebe_fraction
from hil_sim.diesel.ignition import ignition_delay_ms, livengood_wu_crossing
from hil_sim.diesel.injection import InjectionEvent, InjectionSettings, InjectorParameters

__all__ = [
    "CombustionParameters",
    "CombustionResult",
    "CycleVariation",
    "OperatingConditions",
    "burn_cycle",
    "motored_trace",
]


@dataclass(frozen=True)
class OperatingConditions:
    """Section 4.2: intake manifold 1.35 bar and 25 °C, no EGR, rail 125 MPa."""

    intake_pressure_pa: float = 1.35e5
    intake_temperature_k: float = 298.15
    rail_pressure_pa: float = 125e6


@dataclass(frozen=True)
class CombustionParameters:
    """Model constants; the docstrings of the modules that use them say where each comes from."""

    ignition_prefactor_ms: float = 6.0
    physical_delay_ms: float = 0.35
    mixing_time_ms: float = 1.0
    premixed_delay_ratio: float = 0.7  # premixed burn duration / τ_id at its start
    premixed_shape: float = 2.0
    diffusion_duration_deg: float = 35.0
    diffusion_shape: float = 1.0
    pilot_shape: float = 2.0
    pilot_delay_ratio: float = 1.4  # the over-lean pilot burns slower than the main's premixed part
    oxygen_sensitivity: float = 3.0
    combustion_efficiency: float = 0.98
    intake_heating_k: float = 20.0  # residual gas and hot intake port: charge above manifold temperature
    wall_temperature_k: float = 420.0
    # cycle-to-cycle variation (standard deviations)
    ignition_delay_variation: float = 0.05  # relative, lognormal
    duration_variation: float = 0.06  # relative, lognormal
    mixing_time_variation: float = 0.08  # relative, lognormal
    fuel_mass_variation: float = 0.01  # relative, shot-to-shot
    charge_temperature_variation_k: float = 2.0


@dataclass(frozen=True)
class CycleVariation:
    """The random draws of one cycle (1 = nominal for the relative ones)."""

    ignition_delay: float = 1.0
    premixed_duration: float = 1.0
    diffusion_duration: float = 1.0
    mixing_time: float = 1.0
    fuel_mass: float = 1.0
    charge_temperature_k: float = 0.0

    @classmethod
    def draw(cls, rng: np.random.Generator, parameters: CombustionParameters) -> CycleVariation:
        normal = rng.standard_normal(6)
        return cls(
            ignition_delay=math.exp(parameters.ignition_delay_variation * normal[0]),
            premixed_duration=math.exp(parameters.duration_variation * normal[1]),
            diffusion_duration=math.exp(parameters.duration_variation * normal[2]),
            mixing_time=math.exp(parameters.mixing_time_variation * normal[3]),
            fuel_mass=1.0 + parameters.fuel_mass_variation * normal[4],
            charge_temperature_k=parameters.charge_temperature_variation_k * normal[5],
        )


@dataclass(frozen=True)
class CombustionResult:
    """A fired (or misfired) cycle on the grid."""

    trace: CylinderTrace
    motored: CylinderTrace
    heat_release_j: np.ndarray  # combustion heat per step
    pilot: InjectionEvent | None
    main: InjectionEvent | None  # None: a fuel cut (the command injects no fuel), a motored cycle
    pilot_ignition_deg: float | None
    main_ignition_deg: float | None
    main_ignition_delay_ms: float | None
    premixed_share: float
    equivalence_ratio: float

    @property
    def first_ignition_deg(self) -> float | None:
        angles = [a for a in (self.pilot_ignition_deg, self.main_ignition_deg) if a is not None]
        return min(angles) if angles else None


def motored_trace(
    grid: CylinderGrid, conditions: OperatingConditions, parameters: CombustionParameters
) -> CylinderTrace:
    """Step 1 at the nominal charge temperature: it depends only on the speed (grid) and the conditions."""
    start_k = conditions.intake_temperature_k + parameters.intake_heating_k
    air_kg = conditions.intake_pressure_pa * grid.volume_m3[0] / (GAS_CONSTANT_J_PER_KG_K * start_k)
    no_heat = np.zeros(grid.crank_deg.size - 1)
    return solve_pressure(grid, conditions.intake_pressure_pa, air_kg, no_heat, parameters.wall_temperature_k)


def _event(
    grid: CylinderGrid,
    timing_deg_btdc: float,
    pulse_ms: float,
    injector: InjectorParameters,
    conditions: OperatingConditions,
    fuel: FuelProperties,
    motored_pa: np.ndarray,
    speed_rpm: float,
    fuel_scale: float,
) -> InjectionEvent | None:
    duration_ms = injector.hydraulic_duration_ms(pulse_ms)
    if duration_ms <= 0.0:
        return None
    deg_per_ms = 6.0 * speed_rpm / 1000.0
    start = -timing_deg_btdc + injector.opening_delay_ms * deg_per_ms
    cylinder_pa = float(np.interp(start, grid.crank_deg, motored_pa))
    flow = injector.mass_flow_kg_per_s(conditions.rail_pressure_pa, cylinder_pa, fuel.density_kg_per_m3)
    return InjectionEvent(
        start, duration_ms * deg_per_ms, duration_ms, flow * duration_ms * 1e-3 * fuel_scale
    )


def _ignition(
    grid: CylinderGrid,
    trace: CylinderTrace,
    fuel: FuelProperties,
    equivalence_ratio: float,
    prefactor_ms: float,
    start_deg: float,
) -> float | None:
    delay = ignition_delay_ms(
        trace.pressure_pa / 1e5, trace.temperature_k, fuel.cetane_number, equivalence_ratio, prefactor_ms
    )
    return livengood_wu_crossing(grid.crank_deg, delay, grid.step_s * 1e3, start_deg)


@dataclass(frozen=True)
class _CycleSetup:
    """What every step of a cycle needs: the grid, the charge and the draws."""

    grid: CylinderGrid
    fuel: FuelProperties
    parameters: CombustionParameters
    variation: CycleVariation
    start_pa: float
    air_kg: float
    phi: float
    prefactor_ms: float
    deg_per_ms: float
    joules_per_kg: float
    motored: CylinderTrace

    def solve(
        self, heat_steps: np.ndarray, guess: CylinderTrace, from_angle: float, iterations: int
    ) -> CylinderTrace:
        from_step = int(np.searchsorted(self.grid.crank_deg, from_angle))
        return solve_pressure(
            self.grid,
            self.start_pa,
            self.air_kg,
            heat_steps,
            self.parameters.wall_temperature_k,
            guess,
            self.motored.pressure_pa,
            from_step,
            iterations,
        )

    def premixed_duration_deg(self, trace: CylinderTrace, angle: float, ratio: float) -> float:
        """ratio × τ_id at the cylinder state where the premixed burn starts, in crank degrees."""
        pressure = float(np.interp(angle, self.grid.crank_deg, trace.pressure_pa)) / 1e5
        temperature = float(np.interp(angle, self.grid.crank_deg, trace.temperature_k))
        delay = float(
            ignition_delay_ms(pressure, temperature, self.fuel.cetane_number, self.phi, self.prefactor_ms)
        )
        return ratio * self.variation.premixed_duration * delay * self.deg_per_ms


def _pilot_heat(setup: _CycleSetup, pilot: InjectionEvent, soc: float) -> np.ndarray:
    """Cumulative pilot heat (J) on the grid: one premixed Wiebe from ``soc``."""
    parameters = setup.parameters
    duration = setup.premixed_duration_deg(setup.motored, soc, parameters.pilot_delay_ratio)
    fraction = wiebe_fraction(setup.grid.crank_deg, soc, duration, parameters.pilot_shape)
    return pilot.fuel_mass_kg * setup.joules_per_kg * fraction


def _main_heat(
    setup: _CycleSetup, main: InjectionEvent, soc: float, trace: CylinderTrace
) -> tuple[np.ndarray, float]:
    """Cumulative main heat (J): premixed + diffusion Wiebe from ``soc``; and the premixed share."""
    parameters, variation, crank = setup.parameters, setup.variation, setup.grid.crank_deg
    delay_ms = (soc - main.start_deg) / setup.deg_per_ms
    share = premixed_fraction(delay_ms, main.duration_ms, parameters.mixing_time_ms * variation.mixing_time)
    premixed_deg = setup.premixed_duration_deg(trace, soc, parameters.premixed_delay_ratio)
    rate = burn_rate_factor(setup.fuel.oxygen_mass_fraction, parameters.oxygen_sensitivity)
    diffusion_deg = parameters.diffusion_duration_deg * variation.diffusion_duration / rate
    premixed = share * wiebe_fraction(crank, soc, premixed_deg, parameters.premixed_shape)
    diffusion = (1.0 - share) * wiebe_fraction(crank, soc, diffusion_deg, parameters.diffusion_shape)
    return main.fuel_mass_kg * setup.joules_per_kg * (premixed + diffusion), share


def burn_cycle(
    grid: CylinderGrid,
    speed_rpm: float,
    fuel: FuelProperties,
    injection: InjectionSettings,
    injector: InjectorParameters,
    conditions: OperatingConditions,
    parameters: CombustionParameters,
    variation: CycleVariation,
    nominal_motored: CylinderTrace | None = None,
) -> CombustionResult:
    """Steps 1–6 of the module docstring; ``nominal_motored`` (``motored_trace``) may be cached per speed."""
    start_pa = conditions.intake_pressure_pa
    nominal_k = conditions.intake_temperature_k + parameters.intake_heating_k
    start_k = nominal_k + variation.charge_temperature_k
    air_kg = start_pa * grid.volume_m3[0] / (GAS_CONSTANT_J_PER_KG_K * start_k)
    if nominal_motored is None:
        nominal_motored = motored_trace(grid, conditions, parameters)
    # a warmer charge of the same pressure is less mass at proportionally higher temperature: the
    # motored pressure is unchanged to first order (γ(T) and the wall loss move it by ≈ 0.07 %/K, so
    # ≈ 0.15 % at the 2 K standard deviation of the charge temperature)
    motored = CylinderTrace(
        nominal_motored.pressure_pa,
        nominal_motored.temperature_k * (start_k / nominal_k),
        nominal_motored.gamma,
    )

    args = (injector, conditions, fuel, motored.pressure_pa, speed_rpm, variation.fuel_mass)
    main = _event(grid, injection.main_timing_deg_btdc, injection.main_pulse_ms, *args)
    if main is None:
        # a main pulse within the injector's pulse loss injects nothing: the ECU cuts the fuel (it
        # sends pulse 0 before it has seen the engine turn), and a cut stops the pilot as well
        no_heat = np.zeros(grid.crank_deg.size - 1)
        return CombustionResult(motored, motored, no_heat, None, None, None, None, None, 0.0, 0.0)
    pilot = None
    if injection.has_pilot:
        pilot = _event(grid, injection.pilot_timing_deg_btdc, injection.pilot_pulse_ms, *args)
    phi = (main.fuel_mass_kg + (pilot.fuel_mass_kg if pilot else 0.0)) * fuel.stoich_afr / air_kg
    setup = _CycleSetup(
        grid=grid,
        fuel=fuel,
        parameters=parameters,
        variation=variation,
        start_pa=start_pa,
        air_kg=air_kg,
        phi=phi,
        prefactor_ms=parameters.ignition_prefactor_ms * variation.ignition_delay,
        deg_per_ms=6.0 * speed_rpm / 1000.0,
        # past stoichiometric the air, not the fuel, limits what burns
        joules_per_kg=fuel.lower_heating_value_j_per_kg * parameters.combustion_efficiency / max(phi, 1.0),
        motored=motored,
    )

    # 3–4: the pilot ignites on the motored trace; the main on the trace with the pilot burning,
    # or, sooner, once its spray reaches the pilot flame and has passed the physical delay
    pilot_soc = _ignition(grid, motored, fuel, phi, setup.prefactor_ms, pilot.start_deg) if pilot else None
    heat = np.zeros(grid.crank_deg.size)
    before_main = motored
    if pilot is not None and pilot_soc is not None:
        heat = _pilot_heat(setup, pilot, pilot_soc)
        before_main = setup.solve(np.diff(heat), motored, pilot_soc, 2)
    main_soc = _ignition(grid, before_main, fuel, phi, setup.prefactor_ms, main.start_deg)
    if pilot_soc is not None:
        lit = max(main.start_deg, pilot_soc) + parameters.physical_delay_ms * setup.deg_per_ms
        main_soc = lit if main_soc is None else min(main_soc, lit)
    elif pilot is not None and main_soc is not None:
        pilot_soc = main_soc  # a pilot that never ignited by itself burns in the main flame
        heat = _pilot_heat(setup, pilot, pilot_soc)

    # 5–6: the main's heat release and the fired trace
    share = 0.0
    if main_soc is not None:
        main_heat, share = _main_heat(setup, main, main_soc, before_main)
        heat = heat + main_heat
    ignitions = [a for a in (pilot_soc, main_soc) if a is not None]
    heat_steps = np.diff(heat)
    trace = setup.solve(heat_steps, before_main, min(ignitions), 3) if ignitions else motored
    return CombustionResult(
        trace=trace,
        motored=motored,
        heat_release_j=heat_steps,
        pilot=pilot,
        main=main,
        pilot_ignition_deg=pilot_soc,
        main_ignition_deg=main_soc,
        main_ignition_delay_ms=None if main_soc is None else (main_soc - main.start_deg) / setup.deg_per_ms,
        premixed_share=share,
        equivalence_ratio=phi,
    )
