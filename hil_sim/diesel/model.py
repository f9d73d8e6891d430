"""The virtual single-cylinder DI diesel of Chapter 4: one call per engine cycle.

``DieselEngineModel.cycle`` burns one cycle (``combustion.burn_cycle``), measures its MFB from the
pressure trace the way the paper's reference does ((4.2)–(4.4), ``mfb``), and samples the knock
sensor over the window. The ground-truth MFB75 is therefore what a combustion analyser on this
pressure would report, not the Wiebe input.

Reference-method settings: n of (4.4) is fitted on the compression stroke before the first
injection (60° ending 5° before it), and the MFB window runs from the first injection to 90° ATDC
(later if the combustion starts late).

Randomness: cycle k of a model seeded with s draws from ``SeedSequence([s, k])`` only, split into
independent streams for the combustion and for the sensor, so a run is reproducible cycle by
cycle whatever the conditions asked of earlier cycles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from numbers import Real

import numpy as np

from hil_sim.diesel.combustion import (
    CombustionParameters,
    CombustionResult,
    CycleVariation,
    OperatingConditions,
    burn_cycle,
    motored_trace,
)
from hil_sim.diesel.cylinder import CylinderGrid, CylinderTrace
from hil_sim.diesel.fuel import Blend
from hil_sim.diesel.geometry import EngineGeometry
from hil_sim.diesel.injection import InjectionSettings, InjectorParameters
from hil_sim.diesel.knock_sensor import KnockSensor, KnockSensorConfig, to_int16_counts
from hil_sim.diesel.mfb import crossing_angle, fit_polytropic_index, mass_fraction_burned

__all__ = ["SPEED_RANGE_RPM", "DieselCycle", "DieselEngineModel"]

SPEED_RANGE_RPM = (300.0, 6000.0)
MFB_WINDOW_END_DEG = 90.0
_MFB_MIN_BURN_DEG = 60.0  # the window reaches at least this far past a late start of combustion
_POLYTROPIC_FIT_DEG = 60.0
_GRID_CACHE_SIZE = 64


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class DieselCycle:
    """One engine cycle: the knock window the ECU sees, and the truth behind it. Angles in ° ATDC.

    The MFB marks are NaN on a misfire (``misfire``) and when wall losses outweigh the combustion
    rise so that (4.2) has no positive denominator (absurd injections at very low speed).
    """

    cycle_index: int
    speed_rpm: float
    blend: Blend
    injection: InjectionSettings
    window_start_deg: float
    window_end_deg: float
    sample_rate_hz: float
    knock_samples_v: np.ndarray
    knock_full_scale_v: float
    crank_deg: np.ndarray  # the 0.1° grid from BDC (−180) to BDC (+180)
    pressure_bar: np.ndarray
    mfb: np.ndarray  # (4.2) on crank_deg: 0 before the window, 1 after it
    true_mfb10_deg: float
    true_mfb50_deg: float
    true_mfb75_deg: float
    true_mfb90_deg: float
    start_of_combustion_deg: float  # first ignition (the pilot's when there is one); NaN on a misfire
    main_ignition_deg: float
    main_ignition_delay_ms: float
    premixed_share: float
    imep_bar: float  # gross (compression and expansion strokes)
    peak_pressure_bar: float
    max_pressure_rise_bar_per_deg: float
    fuel_mass_mg: float
    polytropic_index: float
    misfire: bool
    knock_angles_deg: np.ndarray = field(repr=False)

    @property
    def sample_count(self) -> int:
        return int(self.knock_samples_v.size)

    def knock_counts(self) -> np.ndarray:
        """The samples as int16 counts of ``knock_full_scale_v``/32768 V, for the KNOCK_SAMPLES frames."""
        return to_int16_counts(self.knock_samples_v, self.knock_full_scale_v)


class DieselEngineModel:
    """Table 4-1 engine, Section 4.2 operating conditions, knock sensor on the cylinder wall."""

    def __init__(
        self,
        geometry: EngineGeometry | None = None,
        sensor_config: KnockSensorConfig | None = None,
        seed: int = 0,
        conditions: OperatingConditions | None = None,
        combustion: CombustionParameters | None = None,
        injector: InjectorParameters | None = None,
        crank_step_deg: float = 0.1,
    ) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed = {seed!r}: must be an int ≥ 0")
        if not (
            isinstance(crank_step_deg, Real)
            and 0.01 <= crank_step_deg <= 1.0
            and (360.0 / crank_step_deg).is_integer()
        ):
            raise ValueError(f"crank_step_deg = {crank_step_deg!r}: must divide 360 and be in [0.01, 1]")
        self.geometry = geometry or EngineGeometry()
        self.sensor = KnockSensor(sensor_config or KnockSensorConfig())
        self.conditions = conditions or OperatingConditions()
        self.combustion = combustion or CombustionParameters()
        self.injector = injector or InjectorParameters()
        self.seed = seed
        self.crank_step_deg = float(crank_step_deg)
        self.cycle_index = 0
        self._grids: dict[float, tuple[CylinderGrid, CylinderTrace]] = {}

    @property
    def sensor_config(self) -> KnockSensorConfig:
        return self.sensor.config

    def cycle(self, speed_rpm: float, blend: Blend, injection: InjectionSettings) -> DieselCycle:
        """Run the next cycle (the counter advances even if this one raises on bad input)."""
        index = self.cycle_index
        self.cycle_index += 1
        return self.cycle_at(index, speed_rpm, blend, injection)

    def cycle_at(
        self, cycle_index: int, speed_rpm: float, blend: Blend, injection: InjectionSettings
    ) -> DieselCycle:
        """Cycle ``cycle_index`` of this seed, without touching the counter (replays, parallel runs)."""
        low, high = SPEED_RANGE_RPM
        if isinstance(speed_rpm, bool) or not isinstance(speed_rpm, Real) or not low <= speed_rpm <= high:
            raise ValueError(f"speed_rpm = {speed_rpm!r}: must be a number in [{low:g}, {high:g}] rpm")
        if not isinstance(blend, Blend):
            raise ValueError(f"blend = {blend!r}: must be a Blend")
        if not isinstance(injection, InjectionSettings):
            raise ValueError(f"injection = {injection!r}: must be an InjectionSettings")
        if isinstance(cycle_index, bool) or not isinstance(cycle_index, int) or cycle_index < 0:
            raise ValueError(f"cycle_index = {cycle_index!r}: must be an int ≥ 0")
        speed = float(speed_rpm)
        combustion_rng, sensor_rng = np.random.default_rng(
            np.random.SeedSequence([self.seed, cycle_index])
        ).spawn(2)
        grid, motored = self._grid(speed)
        fuel = blend.properties
        variation = CycleVariation.draw(combustion_rng, self.combustion)
        parameters = self.combustion
        burn = burn_cycle(
            grid, speed, fuel, injection, self.injector, self.conditions, parameters, variation, motored
        )
        return self._measure(cycle_index, speed, blend, injection, grid, burn, sensor_rng)

    def _grid(self, speed_rpm: float) -> tuple[CylinderGrid, CylinderTrace]:
        """The crank grid and the nominal motored trace of a speed (cached, oldest dropped first)."""
        cached = self._grids.get(speed_rpm)
        if cached is None:
            if len(self._grids) >= _GRID_CACHE_SIZE:
                self._grids.pop(next(iter(self._grids)))
            grid = CylinderGrid.build(self.geometry, speed_rpm, self.crank_step_deg)
            cached = (grid, motored_trace(grid, self.conditions, self.combustion))
            self._grids[speed_rpm] = cached
        return cached

    def _measure(
        self,
        cycle_index: int,
        speed: float,
        blend: Blend,
        injection: InjectionSettings,
        grid: CylinderGrid,
        burn: CombustionResult,
        sensor_rng: np.random.Generator,
    ) -> DieselCycle:
        crank, volume = grid.crank_deg, grid.volume_m3
        pressure = burn.trace.pressure_pa
        events = [e for e in (burn.pilot, burn.main) if e is not None]
        # a fuel cut has no injection: the fit and the MFB origin stay at the commanded main timing
        first_injection = min((e.start_deg for e in events), default=-injection.main_timing_deg_btdc)
        fit_end = first_injection - 5.0
        fit = (crank >= fit_end - _POLYTROPIC_FIT_DEG) & (crank <= fit_end)
        n = fit_polytropic_index(pressure[fit], volume[fit])
        soc = burn.first_ignition_deg
        nan = float("nan")
        mfb = np.zeros(crank.size)
        marks = (nan, nan, nan, nan)
        if soc is not None:
            end = min(max(MFB_WINDOW_END_DEG, soc + _MFB_MIN_BURN_DEG), float(crank[-1]))
            try:
                mfb = mass_fraction_burned(crank, pressure, volume, n, first_injection, end).mfb
                marks = tuple(crossing_angle(crank, mfb, level) for level in (0.10, 0.50, 0.75, 0.90))
            except ValueError:  # wall losses outweigh the combustion rise: the method cannot measure it
                mfb = np.full(crank.size, nan)

        rate_bar_per_ms = (
            (burn.trace.gamma - 1.0) * burn.heat_release_j / grid.mid_volume_m3 / grid.step_s * 1e-8
        )
        injector_knocks = [angle for e in events for angle in (e.start_deg, e.end_deg)]
        samples = self.sensor.samples_v(speed, crank, pressure, rate_bar_per_ms, injector_knocks, sensor_rng)
        cfg = self.sensor.config
        fuel_mg = sum(e.fuel_mass_kg for e in events) * 1e6
        return DieselCycle(
            cycle_index=cycle_index,
            speed_rpm=speed,
            blend=blend,
            injection=injection,
            window_start_deg=cfg.window_start_deg,
            window_end_deg=cfg.window_end_deg,
            sample_rate_hz=cfg.sample_rate_hz,
            knock_samples_v=_frozen(samples),
            knock_full_scale_v=cfg.adc_full_scale_v,
            crank_deg=crank,
            pressure_bar=_frozen(pressure / 1e5),
            mfb=_frozen(mfb),
            true_mfb10_deg=marks[0],
            true_mfb50_deg=marks[1],
            true_mfb75_deg=marks[2],
            true_mfb90_deg=marks[3],
            start_of_combustion_deg=nan if soc is None else soc,
            main_ignition_deg=nan if burn.main_ignition_deg is None else burn.main_ignition_deg,
            main_ignition_delay_ms=nan
            if burn.main_ignition_delay_ms is None
            else burn.main_ignition_delay_ms,
            premixed_share=burn.premixed_share,
            imep_bar=float(np.trapezoid(pressure, volume)) / grid.displacement_m3 / 1e5,
            peak_pressure_bar=float(np.max(pressure)) / 1e5,
            max_pressure_rise_bar_per_deg=float(np.max(np.diff(pressure))) / 1e5 / self.crank_step_deg,
            fuel_mass_mg=fuel_mg,
            polytropic_index=n,
            misfire=soc is None,
            knock_angles_deg=_frozen(self.sensor.sample_angles_deg(speed)),
        )
