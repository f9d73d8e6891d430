"""Combustion of the virtual diesel: phasing, blends, pilot, and the true MFB from the pressure."""

from __future__ import annotations

import numpy as np
import pytest

from hil_sim.diesel import (
    Blend,
    CombustionParameters,
    DieselEngineModel,
    InjectionSettings,
    InjectorParameters,
    mass_fraction_burned,
)

from .conftest import BLENDS, MAIN_13_1500, PILOT_1200, mean_mfb75, run


def test_the_paper_conditions_run_near_5_bar_imep_and_100_bar_peak_pressure() -> None:
    for speed, injection in (MAIN_13_1500, PILOT_1200):
        cycles = run(speed, injection, 0.0)
        assert 4.0 < np.mean([c.imep_bar for c in cycles]) < 7.5
        assert 60.0 < np.mean([c.peak_pressure_bar for c in cycles]) < 110.0


def test_b0_at_13_btdc_reaches_mfb75_where_table_4_2_measured_it() -> None:
    # the one phasing figure the ignition prefactor was calibrated to (Table 4-2: 9.9° ATDC)
    assert mean_mfb75(*MAIN_13_1500, 0.0) == pytest.approx(9.9, abs=1.0)


@pytest.mark.parametrize(("speed", "injection"), [MAIN_13_1500, PILOT_1200])
def test_biodiesel_reaches_mfb75_earlier_than_diesel_at_the_same_injection(
    speed: float, injection: object
) -> None:
    b0, b50, b100 = (mean_mfb75(speed, injection, b) for b in BLENDS)
    assert b0 > b50 > b100
    assert b0 - b100 > 1.0


def test_biodiesel_burns_faster_not_only_earlier() -> None:
    # Fig. 4-8: MFB10 → MFB75 takes fewer degrees with B100 (Section 4.4)
    def spread(blend: float) -> float:
        return float(np.mean([c.true_mfb75_deg - c.true_mfb10_deg for c in run(*MAIN_13_1500, blend)]))

    assert spread(1.0) < spread(0.0)


def test_retarding_the_main_injection_retards_mfb75() -> None:
    timings = (13.0, 10.0, 7.0, 4.0)
    mfb75 = [mean_mfb75(1500.0, InjectionSettings(t, 0.5), 0.0) for t in timings]
    assert np.all(np.diff(mfb75) > 0.0)


def test_with_a_pilot_the_main_burns_mostly_by_diffusion() -> None:
    with_pilot = run(*PILOT_1200, 0.0)
    without = run(1200.0, InjectionSettings(4.0, 0.5), 0.0)
    assert np.mean([c.premixed_share for c in with_pilot]) < 0.5 * np.mean(
        [c.premixed_share for c in without]
    )
    assert np.mean([c.main_ignition_delay_ms for c in with_pilot]) < np.mean(
        [c.main_ignition_delay_ms for c in without]
    )
    assert all(c.start_of_combustion_deg < c.main_ignition_deg for c in with_pilot)


def test_true_mfb_is_the_reference_method_applied_to_the_pressure_trace() -> None:
    cycle = run(*MAIN_13_1500, 0.5)[0]
    volume = DieselEngineModel().geometry.volume_m3(cycle.crank_deg)
    soi = -13.0 + InjectorParameters().opening_delay_ms * 9.0  # the needle lifts after the command, 9°/ms
    curve = mass_fraction_burned(
        cycle.crank_deg, cycle.pressure_bar, volume, cycle.polytropic_index, soi, 90.0
    )
    assert curve.mfb == pytest.approx(cycle.mfb, abs=2e-3)
    assert 1.30 < cycle.polytropic_index < 1.40


def test_cycle_to_cycle_variation_spreads_mfb75_by_under_two_degrees() -> None:
    spread = np.std([c.true_mfb75_deg for c in run(*MAIN_13_1500, 0.0)])
    assert 0.2 < spread < 2.0


def test_at_high_speed_the_long_delay_misfires_without_crashing() -> None:
    cycle = DieselEngineModel(seed=0).cycle(6000.0, Blend(0.0), InjectionSettings(13.0, 0.5))
    assert cycle.misfire
    assert np.isnan(cycle.true_mfb75_deg)
    assert np.all(np.isfinite(cycle.knock_samples_v))
    assert cycle.sample_count == 200  # 120° at 36 000 °/s, 60 kHz


def test_a_production_like_prefactor_fires_at_6000_rpm() -> None:
    # Assanis et al.'s metal-engine A = 2.4 instead of the optical engine's long delays
    model = DieselEngineModel(seed=0, combustion=CombustionParameters(ignition_prefactor_ms=2.4))
    cycle = model.cycle(6000.0, Blend(0.0), InjectionSettings(30.0, 0.6))
    assert not cycle.misfire
    assert cycle.imep_bar > 2.0
