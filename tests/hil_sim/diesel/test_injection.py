"""Injection commands and the fuel they deliver."""

from __future__ import annotations

import numpy as np
import pytest

from hil_sim.diesel import Blend, DieselEngineModel, InjectionSettings, InjectorParameters


def test_the_paper_injector_at_125_mpa_delivers_about_20_mg_in_a_half_millisecond_pulse() -> None:
    # 5 bar IMEP in 0.75 L at ≈ 45 % indicated efficiency needs ≈ 19 mg of diesel
    injector = InjectorParameters()
    flow = injector.mass_flow_kg_per_s(125e6, 6e6, 840.0)
    fuel_mg = flow * injector.hydraulic_duration_ms(0.5) * 1e3
    assert 17.0 < fuel_mg < 23.0


def test_delivered_fuel_follows_the_hydraulic_duration_and_the_square_root_of_density() -> None:
    injector = InjectorParameters()
    assert injector.hydraulic_duration_ms(0.5) == pytest.approx(2 * injector.hydraulic_duration_ms(0.3))
    ratio = injector.mass_flow_kg_per_s(125e6, 6e6, 882.0) / injector.mass_flow_kg_per_s(125e6, 6e6, 840.0)
    assert ratio == pytest.approx((882.0 / 840.0) ** 0.5)


def test_a_pulse_shorter_than_the_needle_needs_injects_nothing() -> None:
    assert InjectorParameters().hydraulic_duration_ms(0.08) == 0.0


def test_a_pilot_too_short_to_lift_the_needle_is_no_pilot() -> None:
    model = DieselEngineModel(seed=0)
    with_dud_pilot = model.cycle_at(0, 1500.0, Blend(0.0), InjectionSettings(13.0, 0.5, 24.0, 0.05))
    without = model.cycle_at(0, 1500.0, Blend(0.0), InjectionSettings(13.0, 0.5))
    assert with_dud_pilot.fuel_mass_mg == pytest.approx(without.fuel_mass_mg)
    assert with_dud_pilot.true_mfb75_deg == pytest.approx(without.true_mfb75_deg)


def test_a_main_pulse_that_injects_nothing_is_a_fuel_cut_a_motored_cycle() -> None:
    model = DieselEngineModel(seed=0)
    for injection in (InjectionSettings(13.0, 0.05), InjectionSettings(4.0, 0.0, 24.0, 0.2)):
        cut = model.cycle(1500.0, Blend(0.0), injection)  # the pilot is cut with the main
        assert cut.misfire and cut.fuel_mass_mg == 0.0
        assert np.isnan(cut.true_mfb75_deg) and np.isnan(cut.start_of_combustion_deg)
        assert cut.imep_bar < 0.0 < cut.peak_pressure_bar
    fired = model.cycle(1500.0, Blend(0.0), InjectionSettings(13.0, 0.5))
    assert not fired.misfire and fired.peak_pressure_bar > cut.peak_pressure_bar


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"main_timing_deg_btdc": 13.0, "main_pulse_ms": -0.1}, "main_pulse_ms"),
        ({"main_timing_deg_btdc": 13.0, "main_pulse_ms": 5.0}, "main_pulse_ms"),
        ({"main_timing_deg_btdc": 90.0, "main_pulse_ms": 0.5}, "main_timing_deg_btdc"),
        ({"main_timing_deg_btdc": float("nan"), "main_pulse_ms": 0.5}, "main_timing_deg_btdc"),
        ({"main_timing_deg_btdc": 13.0, "main_pulse_ms": 0.5, "pilot_pulse_ms": 0.2}, "pilot_pulse_ms"),
        (
            {
                "main_timing_deg_btdc": 13.0,
                "main_pulse_ms": 0.5,
                "pilot_timing_deg_btdc": 10.0,
                "pilot_pulse_ms": 0.2,
            },
            "pilot_timing_deg_btdc",
        ),
        ({"main_timing_deg_btdc": "13", "main_pulse_ms": 0.5}, "main_timing_deg_btdc"),
    ],
)
def test_impossible_injection_settings_are_refused_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        InjectionSettings(**kwargs)


def test_settings_print_as_in_table_4_2() -> None:
    assert InjectionSettings(4.0, 0.5, 24.0, 0.2).label() == "24/0.2 + 4/0.5"
    assert InjectionSettings(13.0, 0.5).label() == "0/0 + 13/0.5"
