"""The Chapter 4 DI diesel behind the engine model's cylinder interface, for a scenario with ``[diesel]``.

Each injection burns one cycle of ``hil_sim.diesel`` (blend from the scenario's schedule, main pulse
from the command or fixed by the bench), reports its `CycleTruth` and keeps the cycle until the
crank has passed the knock window: `completed` hands the node the cycles whose window has closed.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from typing import NamedTuple

from hil_sim.diesel import DIESEL, Blend, DieselCycle, DieselEngineModel, InjectionSettings, KnockSensorConfig
from hil_sim.diesel.injection import MAX_PULSE_MS
from hil_sim.model.cylinder import PHI_FLOOR, Burn, charge
from hil_sim.model.ticks import NEVER, TICK_S
from hil_sim.scenario import DieselSection

__all__ = ["CYCLE_MODULUS", "CycleTruth", "DieselCylinder"]

CYCLE_MODULUS = 4096  # the cycle counter wraps as CRANK_SYNC.CycleCounter (12 bits) does
INITIAL_PULSE_MS = 0.5  # the main pulse before any command (Table 4-2's setting)
_RETAINED_CYCLES = 4  # full cycles kept for plots (knock trace, MFB curve)


class CycleTruth(NamedTuple):
    """What the combustion analyser would have said about one cycle."""

    cycle: int  # CycleCounter as sent
    t_s: float  # injection time
    speed_rpm: float
    biodiesel_fraction: float
    main_pulse_ms: float
    true_mfb75_deg: float  # NaN on a misfire
    imep_bar: float
    fuel_mg: float
    misfire: bool


class DieselCylinder:
    """The diesel's cycles: what each burned, its truth, and the ones whose knock window is still open."""

    def __init__(self, section: DieselSection, initial_lambda: float, seed: int) -> None:
        """``initial_lambda``: the steady cycle at t = 0 (the scenario's injector.initial_lambda)."""
        self.section = section
        self._initial_lambda = initial_lambda
        self.model = DieselEngineModel(
            sensor_config=KnockSensorConfig(
                window_start_deg=section.knock_window_start_deg, window_end_deg=section.knock_window_end_deg
            ),
            seed=seed,
        )
        self._open: deque[tuple[int, DieselCycle, int]] = deque()  # (window end tick, cycle, counter)
        self.window_end_tick = NEVER
        self.truths: list[CycleTruth] = []
        self.recent: deque[DieselCycle] = deque(maxlen=_RETAINED_CYCLES)
        self.cycles = 0

    def biodiesel_fraction(self, t_s: float) -> float:
        return self.section.biodiesel_percent_at(t_s) / 100.0

    def stoich_afr(self, t_s: float) -> float:
        return Blend(self.biodiesel_fraction(t_s)).properties.stoich_afr

    def alpha(self, t_s: float) -> float:
        """Fuel gain of the blend against diesel, the α an AFR controller would identify."""
        return self.stoich_afr(t_s) / DIESEL.stoich_afr

    def start(self, air_g: float) -> tuple[Burn, float]:
        lam = self._initial_lambda
        fuel_mg = air_g * 1000.0 / (self.stoich_afr(0.0) * lam)
        return Burn(0.0, self.alpha(0.0), fuel_mg, lam, 1.0, max(1.0 / lam, PHI_FLOOR)), INITIAL_PULSE_MS

    def inject(self, tick: int, speed_rpm: float, air_g: float, pulse_ms: float) -> Burn:
        """Burn the cycle whose main injection is now; it completes when its knock window has passed."""
        s = self.section
        t_s = tick * TICK_S
        main_pulse = s.main_pulse_ms if s.main_pulse_ms is not None else min(max(pulse_ms, 0.0), MAX_PULSE_MS)
        injection = InjectionSettings(
            s.main_timing_deg_btdc, main_pulse, s.pilot_timing_deg_btdc, s.pilot_pulse_ms
        )
        cycle = self.model.cycle(speed_rpm, Blend(self.biodiesel_fraction(t_s)), injection)
        counter = self.cycles % CYCLE_MODULUS
        self.cycles += 1
        degrees_to_window_end = s.main_timing_deg_btdc + s.knock_window_end_deg
        ticks = math.ceil(degrees_to_window_end / (6.0 * speed_rpm * TICK_S))
        self._open.append((tick + max(ticks, 1), cycle, counter))
        self.window_end_tick = self._open[0][0]
        truth = CycleTruth(
            counter,
            t_s,
            speed_rpm,
            cycle.blend.biodiesel_fraction,
            main_pulse,
            float(cycle.true_mfb75_deg),
            float(cycle.imep_bar),
            float(cycle.fuel_mass_mg),
            bool(cycle.misfire),
        )
        self.truths.append(truth)
        self.recent.append(cycle)
        phi, cylinder_lambda = charge(self.stoich_afr(t_s), truth.fuel_mg, air_g)
        efficiency = 0.0 if truth.misfire else 1.0
        exhaust_phi = max(efficiency * phi, PHI_FLOOR)
        return Burn(0.0, self.alpha(t_s), truth.fuel_mg, cylinder_lambda, efficiency, exhaust_phi)

    def completed(self, tick: int) -> Iterator[tuple[DieselCycle, int]]:
        """(cycle, counter) of every cycle whose knock window closed by ``tick``, oldest first."""
        pending = self._open
        while pending and pending[0][0] <= tick:
            _, cycle, counter = pending.popleft()
            self.window_end_tick = pending[0][0] if pending else NEVER
            yield cycle, counter
