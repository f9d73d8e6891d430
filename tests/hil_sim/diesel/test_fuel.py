"""Blend properties: endpoints, mixing rules, validation."""

from __future__ import annotations

from dataclasses import astuple

import pytest

from hil_sim.diesel import BIODIESEL, DIESEL, Blend


def test_b0_and_b100_are_the_pure_fuels() -> None:
    assert astuple(Blend(0.0).properties) == pytest.approx(astuple(DIESEL))
    assert astuple(Blend(1.0).properties) == pytest.approx(astuple(BIODIESEL))


def test_canola_biodiesel_has_the_higher_cetane_number_and_less_energy_per_kilogram() -> None:
    assert BIODIESEL.cetane_number > DIESEL.cetane_number  # Section 4.1
    assert BIODIESEL.lower_heating_value_j_per_kg < DIESEL.lower_heating_value_j_per_kg
    assert BIODIESEL.stoich_afr < DIESEL.stoich_afr  # fuel-bound oxygen


def test_b50_mixes_cetane_and_density_by_volume_and_energy_by_mass() -> None:
    b50 = Blend(0.5)
    props = b50.properties
    assert props.cetane_number == pytest.approx((DIESEL.cetane_number + BIODIESEL.cetane_number) / 2)
    assert props.density_kg_per_m3 == pytest.approx(
        (DIESEL.density_kg_per_m3 + BIODIESEL.density_kg_per_m3) / 2
    )
    mass = BIODIESEL.density_kg_per_m3 / (BIODIESEL.density_kg_per_m3 + DIESEL.density_kg_per_m3)
    assert b50.biodiesel_mass_fraction == pytest.approx(mass)
    assert b50.biodiesel_mass_fraction > 0.5  # the denser component weighs more
    expected_lhv = DIESEL.lower_heating_value_j_per_kg + mass * (
        BIODIESEL.lower_heating_value_j_per_kg - DIESEL.lower_heating_value_j_per_kg
    )
    assert props.lower_heating_value_j_per_kg == pytest.approx(expected_lhv)


def test_blend_names_follow_the_paper() -> None:
    assert [Blend(x).name for x in (0.0, 0.5, 1.0)] == ["B0", "B50", "B100"]


@pytest.mark.parametrize("fraction", [-0.01, 1.01, float("nan"), "B50", None])
def test_a_blend_outside_0_to_1_is_refused(fraction: object) -> None:
    with pytest.raises(ValueError, match="biodiesel_fraction"):
        Blend(fraction)  # type: ignore[arg-type]
