"""The virtual engine: ENGINE, LNT and HIL nodes of dbc/engine.dbc on a python-can bus.

Fixed 1 ms step. Each tick steps, in pure-Python scalars, the two lags fed by the exhaust: mixing
(τ2·1500/N) and the λ sensor (τ3). Everything else is an event between ticks: an injection (once
per 720° per cylinder) computes that cycle's exhaust Φ and queues it on the delay line; the slug
reaches the sensor location exactly one transport delay later; 10 ms housekeeping runs the
operating-point ramps, the LNT, sensor ageing and the fault windows; frames go out when due.
The intake-manifold and MAF lags have inputs that change only at housekeeping, so their 1 ms
recurrences are evaluated in closed form (x_k = u + (x_0 - u)·(1 - a)^k) where a value is
needed. Speed-dependent coefficients are recomputed only when the speed changes.
See docs/virtual-engine.md.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import can

from hil_sim.codec import SignalReader, SimFrame, TxMessage, load_dbc
from hil_sim.e2e import checksum
from hil_sim.faults import FaultTimeline
from hil_sim.knock_frames import DieselCylinder
from hil_sim.model.combustion import (
    REFERENCE_SPEED_RPM,
    air_mass_flow_g_per_s,
    combustion_efficiency,
    lean_limit_lambda,
)
from hil_sim.model.fuel import FuelSchedule, fuel_gain, stoich_afr
from hil_sim.model.lnt import LeanNoxTrap
from hil_sim.model.noise import noise_streams
from hil_sim.model.profile import OperatingProfile
from hil_sim.scenario import Scenario

__all__ = ["TICK_S", "EngineStats", "Truth", "VirtualEngine"]

TICK_S = 0.001
TICKS_PER_S = 1000
HOUSEKEEPING_TICKS = 10
NEW_SENSOR_TAU_S = 0.2  # Table 3-1: the sensor on the engine; slower than this counts as aged
OUT_OF_RANGE_LAMBDA = 5.5  # raw-valid, above the DBC's plausible 0.6..5
PHI_FLOOR = 1e-3  # a complete misfire still leaves a finite λ for the sensor to clamp
SENSOR_OK, SENSOR_WARMUP, SENSOR_FAULT = 0, 1, 2
INJECTOR_CMD = "INJECTOR_CMD"
MAX_LAMBDA_TRUTH = 6.0  # HIL_TRUTH.TrueLambda range
DIESEL_INITIAL_PULSE_MS = 0.5  # the diesel's main pulse before any INJECTOR_CMD (Table 4-2's setting)
TRUTH_PAGES = (0, 1)  # HIL_TRUTH.TruthPage: 0 AFR truth every 25 ms, 1 combustion truth per cycle
MAX_SPEED_RPM = 8000.0  # ENGINE_SPEED range
MAX_AIR_G_PER_S = 600.0  # MAF range
NEVER = 1 << 62  # a tick no run reaches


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


@dataclass(frozen=True, slots=True)
class EngineStats:
    """Counters since start."""

    commands_received: int
    commands_applied: int
    commands_rejected_checksum: int
    commands_rejected_counter: int  # repeated counter: a stale or frozen sender
    command_counter_gaps: int  # accepted, but frames were lost before it
    injections: int
    frames_sent: dict[str, int]
    frames_suppressed: int  # by *_silent faults


class VirtualEngine:
    """A single- (or multi-) cylinder lean-burn flex-fuel engine with its λ sensor, MAF and LNT.

    ``advance_to(t)`` reads the bus once (applying received INJECTOR_CMD from its first tick on),
    then steps 1 ms ticks up to ``t``, sending every frame due at or before ``t`` with its simulated
    send time as timestamp. Deterministic for a given scenario, seed and command sequence.
    """

    def __init__(
        self,
        bus: can.BusABC,
        scenario: Scenario,
        seed: int | None = None,
        dbc_path: str | os.PathLike[str] | None = None,
        *,
        fd: bool = False,
    ) -> None:
        self.scenario = scenario
        self._bus = bus
        db = load_dbc(dbc_path)
        self._cmd = db.get_message_by_name(INJECTOR_CMD)
        self._read_pulse = SignalReader(self._cmd, "InjectorPulse")
        self._tx_speed, self._tx_maf, self._tx_lambda, self._tx_lnt = (
            TxMessage(db.get_message_by_name(name), TICK_S, fd)
            for name in ("ENGINE_SPEED", "MAF", "LAMBDA", "LNT_REGEN_REQUEST")
        )
        self._tx_truth = TxMessage(db.get_message_by_name("HIL_TRUTH"), TICK_S, fd, pages=TRUTH_PAGES)
        self.diesel = (
            None
            if scenario.diesel is None
            else DieselCylinder(
                scenario.diesel, db, self._tx_truth, scenario.seed if seed is None else seed, TICK_S
            )
        )
        """The Chapter 4 diesel cylinder and its knock frames, when the scenario has [diesel]."""
        self._schedule: list[tuple[TxMessage, Callable[[TxMessage, int], SimFrame | None]]] = [
            (self._tx_speed, self._speed_frame),
            (self._tx_maf, self._maf_frame),
            (self._tx_lambda, self._lambda_frame),
            (self._tx_lnt, self._lnt_frame),
            (self._tx_truth, self._truth_frame),
        ]
        self._noise_injector, self._noise_lambda, self._noise_maf, self._noise_speed = noise_streams(
            scenario.seed if seed is None else seed, 4
        )
        self._profile = OperatingProfile(scenario.profile)
        self._fuel = FuelSchedule(scenario.fuel.initial_ethanol_percent, scenario.fuel.segments)
        self._lnt = LeanNoxTrap(scenario.lnt)
        self._faults = FaultTimeline(scenario.faults, TICKS_PER_S)
        self._init_counters()
        self._init_state()

    # ---------------------------------------------------------------- public
    @property
    def now_s(self) -> float:
        """Simulated time of the last tick stepped (0 before the first advance)."""
        return max(self._tick, 0) * TICK_S

    def advance_to(self, t_s: float) -> None:
        """Apply received commands, then simulate and transmit up to ``t_s`` (no-op if in the past)."""
        self._drain()
        target = math.floor(t_s * TICKS_PER_S + 1e-6)
        tick = self._tick
        while tick < target:
            stop = min(target, self._next_event_tick)
            if stop > tick:
                self._integrate(tick + 1, stop)
                tick = stop
                self._tick = tick
            if tick == self._next_event_tick:
                self._events(tick)

    @property
    def truth(self) -> Truth:
        lnt = self._lnt
        return Truth(
            t_s=self.now_s,
            alpha=self._alpha,
            ethanol_percent=self._ethanol,
            pulse_ms=self._pulse_ms,
            fuel_mg=self._fuel_mg,
            lambda_cylinder=self._lambda_cylinder,
            combustion_efficiency=self._efficiency,
            lambda_exhaust=1.0 / self._phi_mix,
            lambda_sensor_true=1.0 / self._phi_sensor,
            sensor_tau_s=self._sensor_tau_s,
            sensor_aged=self._sensor_tau_s > NEW_SENSOR_TAU_S + 1e-9,
            regen_request=lnt.request,
            regen_active=lnt.active,
            nox_storage_percent=lnt.storage_percent,
            speed_rpm=self._speed_rpm,
            load=self._load,
            air_g_per_s=self._air_at(max(self._tick, 0)),
        )

    def step_truth(self) -> tuple[float, float, float, bool]:
        """(α, exhaust λ, speed, regeneration active) now: the part of `truth` a closed-loop trace
        records every 25 ms, without building all of it."""
        return self._alpha, 1.0 / self._phi_mix, self._speed_rpm, self._lnt.active

    @property
    def stats(self) -> EngineStats:
        return EngineStats(
            commands_received=self._commands_received,
            commands_applied=self._commands_applied,
            commands_rejected_checksum=self._rejected_checksum,
            commands_rejected_counter=self._rejected_counter,
            command_counter_gaps=self._counter_gaps,
            injections=self._injections,
            frames_sent={tx.name: tx.sent for tx, _ in self._schedule}
            | ({} if self.diesel is None else self.diesel.frames_sent),
            frames_suppressed=self._suppressed,
        )

    # ---------------------------------------------------------------- set-up
    def _init_counters(self) -> None:
        self._commands_received = self._commands_applied = 0
        self._rejected_checksum = self._rejected_counter = self._counter_gaps = 0
        self._injections = self._suppressed = 0
        self._last_command_counter: int | None = None

    def _init_state(self) -> None:
        """Steady state at t = 0 under the default pulse (λ = injector.initial_lambda)."""
        sc = self.scenario
        self._tick = -1  # nothing stepped yet; tick 0 is the first
        self._coefficient_speed = math.nan
        self._phase, self._phase_tick, self._dphase = 0.0, 0, 0.0
        self._steady_until_tick = 0
        self._air_in = self._maf_in = math.nan
        self._b_maf = 1.0 - _lag_coefficient(sc.maf_sensor.tau_s)
        speed, load = self._profile.at(0.0)
        self._set_operating_point(speed, load, 0)
        self._air_anchor, self._maf_anchor = (self._air_in, 0), (self._maf_in, 0)

        air_g = self._air_in * self._cycle_per_cylinder
        if self.diesel is None:
            self._ethanol = self._fuel.ethanol_percent(0.0)
            self._alpha = fuel_gain(self._ethanol)
            fuel_mg = air_g * 1000.0 / (stoich_afr(self._ethanol) * sc.injector.initial_lambda)
            self._pulse_ms = sc.injector.dead_time_ms + fuel_mg / sc.injector.static_flow_g_per_s
        else:
            self._ethanol, self._alpha = 0.0, self.diesel.alpha(0.0)
            fuel_mg = air_g * 1000.0 / (self.diesel.stoich_afr(0.0) * sc.injector.initial_lambda)
            self._pulse_ms = DIESEL_INITIAL_PULSE_MS
        self._fuel_mg = fuel_mg
        self._lambda_cylinder = sc.injector.initial_lambda
        self._efficiency = (
            1.0 if self.diesel is not None else self._burn(self._lambda_cylinder, self._ethanol)
        )
        self._phi_in = max(self._efficiency / self._lambda_cylinder, PHI_FLOOR)
        self._phi_mix = self._phi_sensor = self._phi_in
        self._slugs: deque[tuple[int, float]] = deque()  # (arrival tick, Φ) on the delay line
        self._next_arrival_tick = NEVER

        self._sensor_tau_s = sc.lambda_sensor.tau_s
        self._a_sensor = _lag_coefficient(self._sensor_tau_s)
        self._lambda_noise, self._lambda_range = (
            sc.lambda_sensor.noise,
            (sc.lambda_sensor.min_lambda, sc.lambda_sensor.max_lambda),
        )
        self._maf_noise, self._speed_noise_rpm = sc.maf_sensor.noise, sc.speed_sensor.noise_rpm
        ageing = sc.lambda_sensor.ageing
        self._ageing_until_tick = (
            -1 if ageing is None else math.ceil(ageing.end_s * TICKS_PER_S) + HOUSEKEEPING_TICKS
        )
        self._warmup_ticks = round(sc.lambda_sensor.warmup_s * TICKS_PER_S)
        self._next_housekeeping_tick = self._next_frame_tick = self._next_event_tick = 0
        self._next_knock_tick = NEVER
        self._active_faults: frozenset[str] = frozenset()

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
            self._air_anchor, self._maf_anchor = (self._air_at(tick), tick), (self._maf_at(tick), tick)
        self._speed_rpm, self._load = speed_rpm, load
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

    def _air_at(self, tick: int) -> float:
        """Air into the cylinders: the intake-manifold lag of the throttle flow, at ``tick``."""
        start, start_tick = self._air_anchor
        return self._air_in + (start - self._air_in) * self._b_intake ** (tick - start_tick)

    def _maf_at(self, tick: int) -> float:
        """The MAF element's lagged reading of the throttle flow (bias included), at ``tick``."""
        start, start_tick = self._maf_anchor
        return self._maf_in + (start - self._maf_in) * self._b_maf ** (tick - start_tick)

    def _ticks_to_injection(self) -> int:
        return max(1, math.ceil((1.0 - self._phase) / self._dphase - 1e-9))

    def _burn(self, cylinder_lambda: float, ethanol_percent: float) -> float:
        c = self.scenario.combustion
        limit = lean_limit_lambda(ethanol_percent, c.lean_limit_lambda, c.lean_limit_lambda_e85)
        return combustion_efficiency(cylinder_lambda, limit, c.burn_falloff_lambda)

    # ---------------------------------------------------------------- the hot loop
    def _integrate(self, first: int, last: int) -> None:
        """Ticks ``first..last``, no event in between: exhaust mixing, then the sensor lag."""
        phi_in, mix, a_mix, sensor, a_sensor = (
            self._phi_in,
            self._phi_mix,
            self._a_mix,
            self._phi_sensor,
            self._a_sensor,
        )
        for _ in range(last - first + 1):
            mix += a_mix * (phi_in - mix)
            sensor += a_sensor * (mix - sensor)
        self._phi_mix, self._phi_sensor = mix, sensor

    def _events(self, tick: int) -> None:
        if tick == self._next_arrival_tick:
            self._arrive()
        if tick == self._next_injection_tick:
            self._inject(tick)
        if tick == self._next_housekeeping_tick:
            self._housekeeping(tick)
            self._next_housekeeping_tick += HOUSEKEEPING_TICKS
        if tick == self._next_frame_tick:
            self._send_frames(tick)
        if tick == self._next_knock_tick:
            self._send_knock(tick)
        self._next_event_tick = min(
            self._next_arrival_tick,
            self._next_injection_tick,
            self._next_housekeeping_tick,
            self._next_frame_tick,
            self._next_knock_tick,
        )

    def _send_knock(self, tick: int) -> None:
        diesel = self.diesel
        assert diesel is not None
        diesel.send_due(tick, TICK_S, self._bus.send)
        next_send = diesel.next_send_tick
        self._next_knock_tick = NEVER if next_send is None else next_send

    def _arrive(self) -> None:
        """A cycle's exhaust reaches the sensor location; it feeds the mixing from the next tick."""
        slugs = self._slugs
        self._phi_in = slugs.popleft()[1]
        self._next_arrival_tick = slugs[0][0] if slugs else NEVER

    def _inject(self, tick: int) -> None:
        """One injection: the latest command's fuel, burned with the cylinder's air and fuel blend."""
        if self.diesel is None:
            inj = self.scenario.injector
            ethanol = self._fuel.ethanol_percent(tick * TICK_S)
            noise = 1.0 + inj.shot_noise * self._noise_injector.take()
            fuel_mg = max(max(self._pulse_ms - inj.dead_time_ms, 0.0) * inj.static_flow_g_per_s * noise, 0.0)
            phi = stoich_afr(ethanol) * fuel_mg * 1e-3 / (self._air_at(tick) * self._cycle_per_cylinder)
            cylinder_lambda = 1.0 / max(phi, PHI_FLOOR)
            efficiency = self._burn(cylinder_lambda, ethanol)
            alpha = fuel_gain(ethanol)
        else:  # the Chapter 4 diesel: its own injector, cycle-to-cycle variation and misfires
            cycle = self.diesel.inject(tick, TICK_S, self._speed_rpm, self._pulse_ms)
            ethanol, fuel_mg = 0.0, cycle.fuel_mg
            phi = (
                self.diesel.stoich_afr(cycle.t_s)
                * fuel_mg
                * 1e-3
                / (self._air_at(tick) * self._cycle_per_cylinder)
            )
            cylinder_lambda = 1.0 / max(phi, PHI_FLOOR)
            efficiency = 0.0 if cycle.misfire else 1.0
            alpha = self.diesel.alpha(cycle.t_s)
            next_send = self.diesel.next_send_tick
            self._next_knock_tick = NEVER if next_send is None else next_send
        # Pure transport delay; a slug never overtakes the one before it when the engine speeds up.
        slugs = self._slugs
        arrival = tick + self._delay_ticks
        if slugs and arrival <= slugs[-1][0]:
            arrival = slugs[-1][0] + 1
        slugs.append((arrival, max(efficiency * phi, PHI_FLOOR)))
        self._next_arrival_tick = slugs[0][0]
        self._ethanol, self._alpha, self._fuel_mg = ethanol, alpha, fuel_mg
        self._lambda_cylinder, self._efficiency = cylinder_lambda, efficiency
        self._injections += 1
        self._phase = max(self._phase + (tick - self._phase_tick) * self._dphase - 1.0, 0.0)
        self._phase_tick = tick
        self._next_injection_tick = tick + self._ticks_to_injection()

    def _housekeeping(self, tick: int) -> None:
        """The slow 10 ms work: operating-point ramps, sensor ageing, LNT, fault windows."""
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
        self._lnt.step(HOUSEKEEPING_TICKS * TICK_S, 1.0 / self._phi_mix, self._air_at(tick))
        if tick >= self._faults.next_change_tick:
            self._active_faults = self._faults.advance(tick)

    def _age_sensor(self, t_s: float) -> None:
        sensor = self.scenario.lambda_sensor
        ageing = sensor.ageing
        assert ageing is not None
        span = ageing.end_s - ageing.start_s
        progress = 1.0 if t_s >= ageing.end_s else max(t_s - ageing.start_s, 0.0) / span
        self._sensor_tau_s = sensor.tau_s + (ageing.to_tau_s - sensor.tau_s) * progress
        self._a_sensor = _lag_coefficient(self._sensor_tau_s)

    # ---------------------------------------------------------------- CAN
    def _drain(self) -> None:
        recv, cmd_id = self._bus.recv, self._cmd.frame_id
        while (msg := recv(0.0)) is not None:
            if msg.arbitration_id == cmd_id and not msg.is_extended_id:
                self._on_command(msg.data)

    def _on_command(self, data: bytearray) -> None:
        """Apply an INJECTOR_CMD that passes E2E; the engine holds the last good one otherwise."""
        self._commands_received += 1
        if len(data) != 8 or checksum(data, self._cmd.frame_id) != data[0]:
            self._rejected_checksum += 1
            return
        counter = data[1] & 0x0F
        last = self._last_command_counter
        if counter == last:
            self._rejected_counter += 1
            return
        if last is not None and counter != (last + 1) % 16:
            self._counter_gaps += 1
        self._last_command_counter = counter
        self._pulse_ms = self._read_pulse(data)
        self._commands_applied += 1

    def _send_frames(self, tick: int) -> None:
        send, next_tick = self._bus.send, NEVER
        for tx, build in self._schedule:
            if tx.next_tick == tick:
                tx.next_tick += tx.period_ticks
                frame = build(tx, tick)
                if frame is None:
                    self._suppressed += 1
                else:
                    send(frame)
            next_tick = min(next_tick, tx.next_tick)
        self._next_frame_tick = next_tick

    def _speed_frame(self, tx: TxMessage, tick: int) -> SimFrame | None:
        if "speed_silent" in self._active_faults:
            return None
        rpm = self._speed_rpm + self._speed_noise_rpm * self._noise_speed.take()
        tx.values["EngineSpeed"] = min(max(rpm, 0.0), MAX_SPEED_RPM)
        return tx.frame(tick * TICK_S)

    def _maf_frame(self, tx: TxMessage, tick: int) -> SimFrame | None:
        faults = self._active_faults
        if "maf_silent" in faults:
            return None
        if "maf_sna" in faults:
            tx.values["AirMassFlow"] = "SNA"
        else:
            air = self._maf_at(tick) * (1.0 + self._maf_noise * self._noise_maf.take())
            tx.values["AirMassFlow"] = min(max(air, 0.0), MAX_AIR_G_PER_S)
        return tx.frame(tick * TICK_S)

    def _lambda_frame(self, tx: TxMessage, tick: int) -> SimFrame | None:
        """SensorState and λ; a FAULT still carries the reading, so only the state says not to use it."""
        faults = self._active_faults
        if "lambda_silent" in faults:
            return None
        values = tx.values
        if tick < self._warmup_ticks:
            values["Lambda"] = "SNA"
            values["SensorState"] = SENSOR_FAULT if "lambda_fault" in faults else SENSOR_WARMUP
        else:
            low, high = self._lambda_range
            reading = (1.0 + self._lambda_noise * self._noise_lambda.take()) / self._phi_sensor
            reading = low if reading < low else high if reading > high else reading
            values["Lambda"] = OUT_OF_RANGE_LAMBDA if "lambda_out_of_range" in faults else reading
            values["SensorState"] = SENSOR_FAULT if "lambda_fault" in faults else SENSOR_OK
        return tx.frame(
            tick * TICK_S,
            bad_checksum="lambda_bad_checksum" in faults,
            freeze_counter="lambda_frozen_counter" in faults,
        )

    def _lnt_frame(self, tx: TxMessage, tick: int) -> SimFrame:
        lnt, values = self._lnt, tx.values
        values["RegenRequest"] = int(lnt.request)
        values["TargetLambda"] = self.scenario.lnt.target_lambda
        values["NoxStorage"] = lnt.storage_percent
        return tx.frame(tick * TICK_S)

    def _truth_frame(self, tx: TxMessage, tick: int) -> SimFrame:
        values = tx.values
        values["TrueAlpha"] = self._alpha
        values["TrueLambda"] = min(1.0 / self._phi_mix, MAX_LAMBDA_TRUTH)
        values["TrueEthanol"] = self._ethanol
        values["TrueRegenActive"] = int(self._lnt.active)
        values["TrueSensorAged"] = int(self._sensor_tau_s > NEW_SENSOR_TAU_S + 1e-9)
        return tx.frame(tick * TICK_S)


def _lag_coefficient(tau_s: float) -> float:
    """Exact 1 ms discretisation of a first-order lag: x += a (u - x), a = 1 - e^(-dt/τ)."""
    return -math.expm1(-TICK_S / tau_s)
