"""The engine model: air path, cylinder, exhaust, λ-sensor lag and LNT, stepped in 1 ms ticks on
the commanded injector pulse. No bus: ``hil_sim.node`` reads commands and sends the frames.

Each tick steps, in pure-Python scalars, the two lags fed by the exhaust: mixing (τ2·1500/N) and
the λ sensor (τ3). Everything else is an event between ticks: an injection (once per 720° per
cylinder) burns that cycle in the cylinder and queues its exhaust Φ on the delay line; the slug
reaches the sensor location exactly one transport delay later; 10 ms housekeeping runs the
operating-point ramps, the LNT and sensor ageing. The intake-manifold and MAF lags have inputs
that change only at housekeeping, so their 1 ms recurrences are evaluated in closed form
(x_k = u + (x_0 - u)·(1 - a)^k) where a value is needed. Speed-dependent coefficients are
recomputed only when the speed changes. See docs/virtual-engine.md.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

from hil_sim.model.combustion import REFERENCE_SPEED_RPM, air_mass_flow_g_per_s
from hil_sim.model.cylinder import Burn, Cylinder, GasolineCylinder
from hil_sim.model.diesel_cylinder import DieselCylinder
from hil_sim.model.lnt import LeanNoxTrap
from hil_sim.model.noise import noise_streams
from hil_sim.model.profile import OperatingProfile
from hil_sim.model.sensors import Sensors
from hil_sim.model.ticks import NEVER, TICK_S, TICKS_PER_S
from hil_sim.scenario import Scenario

__all__ = ["HOUSEKEEPING_TICKS", "EngineModel", "Truth"]

HOUSEKEEPING_TICKS = 10
NEW_SENSOR_TAU_S = 0.2  # Table 3-1: the sensor on the engine; slower than this counts as aged


class Truth(NamedTuple):
    """What the engine really does at ``t_s``; the ECU never sees this (HIL_TRUTH is for tests)."""

    t_s: float
    alpha: float  # fuel gain of the fuel in the cylinder (last injection)
    ethanol_percent: float
    pulse_ms: float  # the command being applied
    fuel_mg: float  # last injection, with its shot-to-shot noise
    lambda_cylinder: float  # last cycle, before partial burn
    combustion_efficiency: float  # last cycle
    lambda_exhaust: float  # at the sensor location, before the sensor lag (TrueLambda)
    lambda_sensor_true: float  # the sensor's lagged reading without noise or clamping
    sensor_tau_s: float
    sensor_aged: bool
    regen_request: bool
    regen_active: bool
    nox_storage_percent: float
    speed_rpm: float
    load: float
    air_g_per_s: float  # into the cylinders (after the intake manifold)


class EngineModel:
    """A single- (or multi-) cylinder lean-burn engine (gasoline/ethanol, or the Chapter 4 diesel when
    the scenario has ``[diesel]``) with its exhaust, λ sensor, MAF and LNT.

    `step_to(tick)` advances the physics; `command(pulse_ms)` applies a new injector pulse from the
    next injection on. Deterministic for a given scenario, seed and command sequence.
    """

    tick: int  # the last tick stepped (-1: none yet)
    next_event_tick: int
    phi_mix: float  # Φ at the sensor location, after exhaust mixing
    phi_sensor: float  # Φ the λ sensor element sees, after its lag
    _phi_in: float
    _a_mix: float
    _a_sensor: float
    _cycle_per_cylinder: float

    def __init__(self, scenario: Scenario, seed: int | None = None) -> None:
        self.scenario = scenario
        seed = scenario.seed if seed is None else seed
        injector_noise, lambda_noise, maf_noise, speed_noise = noise_streams(seed, 4)
        self.diesel = (
            None
            if scenario.diesel is None
            else DieselCylinder(scenario.diesel, scenario.injector.initial_lambda, seed)
        )
        """The Chapter 4 diesel cylinder, when the scenario has [diesel]."""
        self.cylinder: Cylinder = self.diesel or GasolineCylinder(scenario, injector_noise)
        self.sensors = Sensors(self, scenario, lambda_noise, maf_noise, speed_noise)
        self.lnt = LeanNoxTrap(scenario.lnt)
        self._profile = OperatingProfile(scenario.profile)
        self.injections = 0
        self._init_state()

    # ---------------------------------------------------------------- public
    def command(self, pulse_ms: float) -> None:
        """The injector pulse of every injection from now on."""
        self.pulse_ms = pulse_ms

    def step_to(self, tick: int) -> None:
        """Step the lags tick by tick through ``tick`` (<= `next_event_tick`), then run the events
        due at it."""
        if tick > self.tick:
            phi_in, mix, a_mix, sensor, a_sensor = (
                self._phi_in,
                self.phi_mix,
                self._a_mix,
                self.phi_sensor,
                self._a_sensor,
            )
            for _ in range(tick - self.tick):
                mix += a_mix * (phi_in - mix)
                sensor += a_sensor * (mix - sensor)
            self.phi_mix, self.phi_sensor = mix, sensor
            self.tick = tick
        if tick == self.next_event_tick:
            self._events(tick)

    @property
    def now_s(self) -> float:
        """Simulated time of the last tick stepped (0 before the first)."""
        return max(self.tick, 0) * TICK_S

    @property
    def sensor_aged(self) -> bool:
        return self.sensor_tau_s > NEW_SENSOR_TAU_S + 1e-9

    @property
    def truth(self) -> Truth:
        lnt = self.lnt
        return Truth(
            t_s=self.now_s,
            alpha=self.alpha,
            ethanol_percent=self.ethanol_percent,
            pulse_ms=self.pulse_ms,
            fuel_mg=self.fuel_mg,
            lambda_cylinder=self.lambda_cylinder,
            combustion_efficiency=self.efficiency,
            lambda_exhaust=1.0 / self.phi_mix,
            lambda_sensor_true=1.0 / self.phi_sensor,
            sensor_tau_s=self.sensor_tau_s,
            sensor_aged=self.sensor_aged,
            regen_request=lnt.request,
            regen_active=lnt.active,
            nox_storage_percent=lnt.storage_percent,
            speed_rpm=self.speed_rpm,
            load=self.load,
            air_g_per_s=self.air_at(max(self.tick, 0)),
        )

    def step_truth(self) -> tuple[float, float, float, bool]:
        """(α, exhaust λ, speed, regeneration active) now: the part of `truth` a closed-loop trace
        records every 25 ms, without building all of it."""
        return self.alpha, 1.0 / self.phi_mix, self.speed_rpm, self.lnt.active

    def air_at(self, tick: int) -> float:
        """Air into the cylinders: the intake-manifold lag of the throttle flow, at ``tick``."""
        start, start_tick = self._air_anchor
        return self._air_in + (start - self._air_in) * self._b_intake ** (tick - start_tick)

    def maf_at(self, tick: int) -> float:
        """The MAF element's lagged reading of the throttle flow (bias included), at ``tick``."""
        start, start_tick = self._maf_anchor
        return self._maf_in + (start - self._maf_in) * self._b_maf ** (tick - start_tick)

    # ---------------------------------------------------------------- set-up
    def _init_state(self) -> None:
        """Steady state at t = 0 under the default pulse (λ = injector.initial_lambda)."""
        sc = self.scenario
        self.tick = -1  # nothing stepped yet; tick 0 is the first
        self._coefficient_speed = math.nan
        self._phase, self._phase_tick, self._dphase = 0.0, 0, 0.0
        self._steady_until_tick = 0
        self._air_in = self._maf_in = math.nan
        self._b_maf = 1.0 - _lag_coefficient(sc.maf_sensor.tau_s)
        speed, load = self._profile.at(0.0)
        self._set_operating_point(speed, load, 0)
        self._air_anchor, self._maf_anchor = (self._air_in, 0), (self._maf_in, 0)

        burn, self.pulse_ms = self.cylinder.start(self._air_in * self._cycle_per_cylinder)
        self._take(burn)
        self._phi_in = burn.exhaust_phi
        self.phi_mix = self.phi_sensor = self._phi_in
        self._slugs: deque[tuple[int, float]] = deque()  # (arrival tick, Φ) on the delay line
        self._next_arrival_tick = NEVER

        self.sensor_tau_s = sc.lambda_sensor.tau_s
        self._a_sensor = _lag_coefficient(self.sensor_tau_s)
        ageing = sc.lambda_sensor.ageing
        self._ageing_until_tick = (
            -1 if ageing is None else math.ceil(ageing.end_s * TICKS_PER_S) + HOUSEKEEPING_TICKS
        )
        self._next_housekeeping_tick = self.next_event_tick = 0

    def _take(self, burn: Burn) -> None:
        """The cycle's figures become the truth of the last injection."""
        self.ethanol_percent, self.alpha, self.fuel_mg = burn.ethanol_percent, burn.alpha, burn.fuel_mg
        self.lambda_cylinder, self.efficiency = burn.cylinder_lambda, burn.efficiency

    def _delay_ticks_at(self, speed_rpm: float) -> int:
        """Injection to sensor location: the rest of the cycle to exhaust-valve opening, then transport."""
        ex = self.scenario.exhaust
        delay_s = (
            ex.injection_to_exhaust_deg / 6.0 / speed_rpm
            + ex.transport_delay_s * REFERENCE_SPEED_RPM / speed_rpm
        )
        return round(delay_s * TICKS_PER_S)

    def _set_operating_point(self, speed_rpm: float, load: float, tick: int) -> None:
        """New speed/load; speed-dependent coefficients only when the speed really changed."""
        sc = self.scenario
        eng = sc.engine
        if not math.isnan(self._air_in):  # re-anchor the closed-form lags at their current value
            self._air_anchor, self._maf_anchor = (self.air_at(tick), tick), (self.maf_at(tick), tick)
        self.speed_rpm, self.load = speed_rpm, load
        self._air_in = air_mass_flow_g_per_s(
            speed_rpm,
            load,
            eng.displacement_l,
            eng.air_density_kg_per_m3,
            eng.volumetric_efficiency_full_load,
        )
        self._maf_in = self._air_in * (1.0 + sc.maf_sensor.bias)
        if speed_rpm == self._coefficient_speed:
            return
        self._coefficient_speed = speed_rpm
        scale = REFERENCE_SPEED_RPM / speed_rpm
        self._b_intake = 1.0 - _lag_coefficient(eng.intake_tau_s * scale)
        self._a_mix = _lag_coefficient(sc.exhaust.mixing_tau_s * scale)
        self._delay_ticks = self._delay_ticks_at(speed_rpm)
        self._cycle_per_cylinder = 120.0 / (speed_rpm * eng.cylinders)  # s of air flow per injection
        self._phase += (tick - self._phase_tick) * self._dphase
        self._phase_tick = tick
        self._dphase = TICK_S / self._cycle_per_cylinder
        self._next_injection_tick = tick + self._ticks_to_injection()

    def _ticks_to_injection(self) -> int:
        return max(1, math.ceil((1.0 - self._phase) / self._dphase - 1e-9))

    # ---------------------------------------------------------------- events
    def _events(self, tick: int) -> None:
        if tick == self._next_arrival_tick:
            self._arrive()
        if tick == self._next_injection_tick:
            self._inject(tick)
        if tick == self._next_housekeeping_tick:
            self._housekeeping(tick)
            self._next_housekeeping_tick += HOUSEKEEPING_TICKS
        self.next_event_tick = min(
            self._next_arrival_tick, self._next_injection_tick, self._next_housekeeping_tick
        )

    def _arrive(self) -> None:
        """A cycle's exhaust reaches the sensor location; it feeds the mixing from the next tick."""
        slugs = self._slugs
        self._phi_in = slugs.popleft()[1]
        self._next_arrival_tick = slugs[0][0] if slugs else NEVER

    def _inject(self, tick: int) -> None:
        """One injection: the latest command's fuel, burned in the cylinder with the cycle's air."""
        burn = self.cylinder.inject(
            tick, self.speed_rpm, self.air_at(tick) * self._cycle_per_cylinder, self.pulse_ms
        )
        # Pure transport delay; a slug never overtakes the one before it when the engine speeds up.
        slugs = self._slugs
        arrival = tick + self._delay_ticks
        if slugs and arrival <= slugs[-1][0]:
            arrival = slugs[-1][0] + 1
        slugs.append((arrival, burn.exhaust_phi))
        self._next_arrival_tick = slugs[0][0]
        self._take(burn)
        self.injections += 1
        self._phase = max(self._phase + (tick - self._phase_tick) * self._dphase - 1.0, 0.0)
        self._phase_tick = tick
        self._next_injection_tick = tick + self._ticks_to_injection()

    def _housekeeping(self, tick: int) -> None:
        """The slow 10 ms work: operating-point ramps, sensor ageing, LNT."""
        t_s = tick * TICK_S
        if tick >= self._steady_until_tick:
            speed, load = self._profile.at(t_s)
            self._set_operating_point(speed, load, tick)
            steady = self._profile.steady_until(t_s)
            if math.isinf(steady):
                self._steady_until_tick = NEVER
            else:
                self._steady_until_tick = math.ceil(steady * TICKS_PER_S) if steady > t_s else tick + 1
        if tick <= self._ageing_until_tick:
            self._age_sensor(t_s)
        self.lnt.step(HOUSEKEEPING_TICKS * TICK_S, 1.0 / self.phi_mix, self.air_at(tick))

    def _age_sensor(self, t_s: float) -> None:
        sensor = self.scenario.lambda_sensor
        ageing = sensor.ageing
        assert ageing is not None
        span = ageing.end_s - ageing.start_s
        progress = 1.0 if t_s >= ageing.end_s else max(t_s - ageing.start_s, 0.0) / span
        self.sensor_tau_s = sensor.tau_s + (ageing.to_tau_s - sensor.tau_s) * progress
        self._a_sensor = _lag_coefficient(self.sensor_tau_s)


def _lag_coefficient(tau_s: float) -> float:
    """Exact 1 ms discretisation of a first-order lag: x += a (u - x), a = 1 - e^(-dt/τ)."""
    return -math.expm1(-TICK_S / tau_s)
