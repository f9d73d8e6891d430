"""Injection commands (Table 4-2: timing °BTDC and pulse ms, main and optional pilot) and what they deliver.

The paper's injector: a Siemens piezo injector, 6 holes of 0.185 mm, rail at 125 MPa (Section 4.2).
The delivered rate is the orifice equation ṁ = C_d A √(2 ρ Δp) with Δp = rail − cylinder pressure;
C_d = 0.70 is typical of sharp-edged diesel nozzle holes. The needle lifts ``opening_delay_ms``
after the command starts and the electrical pulse is longer than the hydraulic one by
``pulse_loss_ms`` (opening and closing ramps): with these, 0.5 ms delivers ≈ 20 mg of diesel, the
≈ 5 bar IMEP of the tests, and a 0.2 ms pilot ≈ 5 mg. A pulse not longer than the loss injects
nothing (the piezo stack never lifts the needle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["MAX_PULSE_MS", "InjectionEvent", "InjectionSettings", "InjectorParameters"]

MAX_PULSE_MS = 3.0
_TIMING_RANGE_DEG_BTDC = (-20.0, 60.0)


def _check_number(owner: str, name: str, value: object, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{owner}.{name} = {value!r}: must be a finite number")
    if not low <= value <= high:
        raise ValueError(f"{owner}.{name} = {value!r}: must be in [{low}, {high}]")
    return float(value)


@dataclass(frozen=True)
class InjectionSettings:
    """Main injection and optional pilot: command start in °BTDC (positive before TDC), pulse in ms."""

    main_timing_deg_btdc: float
    main_pulse_ms: float
    pilot_timing_deg_btdc: float | None = None
    pilot_pulse_ms: float = 0.0

    def __post_init__(self) -> None:
        owner = "InjectionSettings"
        _check_number(owner, "main_timing_deg_btdc", self.main_timing_deg_btdc, *_TIMING_RANGE_DEG_BTDC)
        _check_number(owner, "main_pulse_ms", self.main_pulse_ms, 0.0, MAX_PULSE_MS)
        _check_number(owner, "pilot_pulse_ms", self.pilot_pulse_ms, 0.0, MAX_PULSE_MS)
        if self.pilot_timing_deg_btdc is None:
            if self.pilot_pulse_ms != 0.0:
                raise ValueError(
                    f"{owner}.pilot_pulse_ms = {self.pilot_pulse_ms!r} without a pilot_timing_deg_btdc"
                )
            return
        pilot = _check_number(
            owner, "pilot_timing_deg_btdc", self.pilot_timing_deg_btdc, *_TIMING_RANGE_DEG_BTDC
        )
        if pilot <= self.main_timing_deg_btdc:
            raise ValueError(
                f"{owner}.pilot_timing_deg_btdc = {pilot!r}: the pilot must start before the main "
                f"injection ({self.main_timing_deg_btdc!r} °BTDC)"
            )

    @property
    def has_pilot(self) -> bool:
        return self.pilot_timing_deg_btdc is not None and self.pilot_pulse_ms > 0.0

    def label(self) -> str:
        """Table 4-2 style: 'pilot °/ms + main °/ms'."""
        main = f"{self.main_timing_deg_btdc:g}/{self.main_pulse_ms:g}"
        if not self.has_pilot:
            return f"0/0 + {main}"
        return f"{self.pilot_timing_deg_btdc:g}/{self.pilot_pulse_ms:g} + {main}"


@dataclass(frozen=True)
class InjectorParameters:
    """The piezo common-rail injector of Section 4.2."""

    holes: int = 6
    hole_diameter_m: float = 0.185e-3
    discharge_coefficient: float = 0.70
    opening_delay_ms: float = 0.12
    pulse_loss_ms: float = 0.10

    def mass_flow_kg_per_s(self, rail_pa: float, cylinder_pa: float, density_kg_per_m3: float) -> float:
        """Orifice flow C_d A √(2 ρ Δp) of all holes together."""
        area = self.holes * math.pi * self.hole_diameter_m**2 / 4.0
        return (
            self.discharge_coefficient
            * area
            * math.sqrt(2.0 * density_kg_per_m3 * max(rail_pa - cylinder_pa, 0.0))
        )

    def hydraulic_duration_ms(self, pulse_ms: float) -> float:
        return max(pulse_ms - self.pulse_loss_ms, 0.0)


@dataclass(frozen=True)
class InjectionEvent:
    """One hydraulic injection: needle open from ``start_deg`` (ATDC) for ``duration_deg``."""

    start_deg: float
    duration_deg: float
    duration_ms: float
    fuel_mass_kg: float

    @property
    def end_deg(self) -> float:
        return self.start_deg + self.duration_deg
