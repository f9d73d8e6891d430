"""Diesel/biodiesel blends: B0 (No. 2 diesel), B100 (canola methyl ester, the paper's biodiesel) and between.

Pure-fuel values are typical ones, inside the ranges tabulated in the NREL *Biodiesel Handling and
Use Guide* (4th ed., 2009) and the review of Hoekman et al. (2012, Renew. Sustain. Energy Rev. 16,
143–169): No. 2 diesel CN 46, LHV 42.8 MJ/kg, 840 kg/m³, no oxygen; canola methyl ester CN 55,
LHV 37.4 MJ/kg, 882 kg/m³, 10.8 % oxygen by mass (methyl oleate C19H36O2 has 10.8 %). The
stoichiometric AFRs follow from the compositions: 14.5 (≈C12H23) and 12.5 (methyl oleate: 27 mol O2
per mol). The paper notes only that canola biodiesel has the higher cetane number (Section 4.1).

Blend ``biodiesel_fraction`` is by volume, as B50 means. Mixing rules after Benjumea et al. (2008,
Fuel 87, 2069–2075), who found linear (Kay's) rules adequate for blends: density and cetane number
linear in the volume fraction; heating value, stoichiometric AFR and oxygen content, which are per
kilogram of fuel, linear in the mass fraction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

__all__ = ["BIODIESEL", "DIESEL", "Blend", "FuelProperties"]


@dataclass(frozen=True)
class FuelProperties:
    """What the combustion model needs of a fuel."""

    cetane_number: float
    lower_heating_value_j_per_kg: float
    density_kg_per_m3: float
    stoich_afr: float
    oxygen_mass_fraction: float


DIESEL = FuelProperties(
    cetane_number=46.0,
    lower_heating_value_j_per_kg=42.8e6,
    density_kg_per_m3=840.0,
    stoich_afr=14.5,
    oxygen_mass_fraction=0.0,
)
BIODIESEL = FuelProperties(
    cetane_number=55.0,
    lower_heating_value_j_per_kg=37.4e6,
    density_kg_per_m3=882.0,
    stoich_afr=12.5,
    oxygen_mass_fraction=0.108,
)


@dataclass(frozen=True)
class Blend:
    """A blend by its biodiesel volume fraction: 0 for B0, 0.5 for B50, 1 for B100."""

    biodiesel_fraction: float

    def __post_init__(self) -> None:
        fraction = self.biodiesel_fraction
        if not (isinstance(fraction, Real) and math.isfinite(fraction) and 0.0 <= fraction <= 1.0):
            raise ValueError(f"Blend.biodiesel_fraction = {fraction!r}: must be a number in [0, 1]")

    @property
    def name(self) -> str:
        return f"B{round(100 * self.biodiesel_fraction)}"

    @property
    def biodiesel_mass_fraction(self) -> float:
        volume = self.biodiesel_fraction
        bio = volume * BIODIESEL.density_kg_per_m3
        return bio / (bio + (1.0 - volume) * DIESEL.density_kg_per_m3)

    @property
    def properties(self) -> FuelProperties:
        volume, mass = self.biodiesel_fraction, self.biodiesel_mass_fraction

        def by_volume(diesel: float, bio: float) -> float:
            return diesel + volume * (bio - diesel)

        def by_mass(diesel: float, bio: float) -> float:
            return diesel + mass * (bio - diesel)

        return FuelProperties(
            cetane_number=by_volume(DIESEL.cetane_number, BIODIESEL.cetane_number),
            lower_heating_value_j_per_kg=by_mass(
                DIESEL.lower_heating_value_j_per_kg, BIODIESEL.lower_heating_value_j_per_kg
            ),
            density_kg_per_m3=by_volume(DIESEL.density_kg_per_m3, BIODIESEL.density_kg_per_m3),
            stoich_afr=by_mass(DIESEL.stoich_afr, BIODIESEL.stoich_afr),
            oxygen_mass_fraction=by_mass(DIESEL.oxygen_mass_fraction, BIODIESEL.oxygen_mass_fraction),
        )
