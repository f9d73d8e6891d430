"""Fuel properties and the fuel-line transitions (the truth the ECU has to identify)."""

from __future__ import annotations

import numpy as np
import pytest

from hil_sim import load_scenario
from hil_sim.model.fuel import FuelSchedule, fuel_gain, stoich_afr
from hil_sim.scenario import SlowFastSlowSegment, StepSegment, TwoPhaseSegment
from tests.hil_sim.conftest import Rig


def curve(schedule: FuelSchedule, start: float, end: float, times: np.ndarray) -> np.ndarray:
    """Fraction of the change done at ``times`` (s after the segment start)."""
    return (np.array([schedule.ethanol_percent(t) for t in times]) - start) / (end - start)


def time_to(fraction: float, schedule: FuelSchedule, start: float, end: float) -> float:
    times = np.arange(0.0, 1000.0, 0.05)
    return float(times[np.argmax(curve(schedule, start, end, times) >= fraction)])


def test_gasoline_and_e85_stoichiometry_and_fuel_gain() -> None:
    assert (stoich_afr(0.0), stoich_afr(85.0)) == (14.6, pytest.approx(9.7))
    assert fuel_gain(85.0) == pytest.approx(0.664, abs=5e-4)


def test_step_changes_the_fuel_at_its_start() -> None:
    schedule = FuelSchedule(0.0, [StepSegment(kind="step", start_s=10.0, to_ethanol_percent=85.0)])
    assert (schedule.ethanol_percent(9.999), schedule.ethanol_percent(10.0)) == (0.0, 85.0)


def test_slow_fast_slow_is_an_s_curve_complete_at_its_duration() -> None:
    segment = SlowFastSlowSegment(kind="slow-fast-slow", start_s=0.0, to_ethanol_percent=85.0)
    fraction = curve(FuelSchedule(0.0, [segment]), 0.0, 85.0, np.arange(0.0, 701.0, 1.0))
    slope = np.diff(fraction)
    assert fraction[140] < 0.01  # slow start
    assert 250 < np.argmax(slope) < 450  # fast middle
    assert 0.3 < fraction[400] - fraction[300] < 0.45  # Fig. 3-10: ~40 % between 300 s and 400 s
    assert fraction[700] == pytest.approx(0.99, abs=1e-6)
    assert np.all(slope >= 0)


def test_two_phase_goes_from_0_67_to_0_83_in_25_s_and_completes_at_its_duration() -> None:
    segment = TwoPhaseSegment(kind="two-phase", start_s=0.0, to_ethanol_percent=0.0)
    schedule = FuelSchedule(85.0, [segment])
    assert fuel_gain(schedule.ethanol_percent(25.0)) == pytest.approx(0.83, abs=0.005)
    assert curve(schedule, 85.0, 0.0, np.array([625.0]))[0] == pytest.approx(0.99, abs=1e-3)


def test_e85_to_gasoline_is_faster_than_gasoline_to_e85_with_the_defaults() -> None:
    to_e85 = FuelSchedule(
        0.0, [SlowFastSlowSegment(kind="slow-fast-slow", start_s=0.0, to_ethanol_percent=85.0)]
    )
    to_gasoline = FuelSchedule(85.0, [TwoPhaseSegment(kind="two-phase", start_s=0.0, to_ethanol_percent=0.0)])
    for fraction in (0.1, 0.3, 0.5, 0.7, 0.9, 0.99):
        assert time_to(fraction, to_gasoline, 85.0, 0.0) < time_to(fraction, to_e85, 0.0, 85.0)


def test_segments_chain_from_where_the_previous_one_ended() -> None:
    schedule = FuelSchedule(
        0.0,
        [
            StepSegment(kind="step", start_s=1.0, to_ethanol_percent=50.0),
            SlowFastSlowSegment(kind="slow-fast-slow", start_s=2.0, to_ethanol_percent=0.0, duration_s=10.0),
        ],
    )
    assert schedule.ethanol_percent(2.0) == 50.0
    assert schedule.ethanol_percent(12.0) == pytest.approx(0.5, abs=1e-6)


def test_the_engine_burns_the_scheduled_fuel_and_reports_it_as_truth(make_rig) -> None:
    rig: Rig = make_rig(load_scenario("fuel-switch-step"))
    rig.run_to(9.9)
    assert rig.engine.truth.alpha == 1.0
    rig.run_to(10.2)
    assert rig.engine.truth.alpha == pytest.approx(9.7 / 14.6)
    truth = rig.decoded("HIL_TRUTH")[-1][1]
    assert (truth["TrueAlpha"], truth["TrueEthanol"]) == (pytest.approx(0.6644, abs=1e-4), 85.0)
