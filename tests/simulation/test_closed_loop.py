"""The closed loop on the virtual engine over the lockstep bus, in simulated time (deterministic seeds).

These pin what the loop does today; where it stands against the paper's figures is in docs/simulation.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.calibration import with_updates
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.simulation.lockstep import run_scenario


@pytest.fixture(scope="module")
def fuel_switch(calibration):
    return run_scenario(calibration, "fuel-switch-step")


def test_same_seed_gives_identical_runs(calibration):
    first = run_scenario(calibration, "steady-gasoline", seed=3)
    second = run_scenario(calibration, "steady-gasoline", seed=3)
    np.testing.assert_array_equal(first.trace.alpha_hat, second.trace.alpha_hat)
    np.testing.assert_array_equal(first.trace.pulse_ms, second.trace.pulse_ms)


def test_fuel_switch_is_identified_within_the_papers_seven_seconds(fuel_switch):
    m = fuel_switch.metrics
    assert m.fuel_switch_s == pytest.approx(10.0, abs=0.05)
    assert m.alpha_reach_time_s is not None and m.alpha_reach_time_s <= 7.0
    assert abs(m.alpha_bias_pct) < 2.0


def test_alpha_stays_near_e85_between_regenerations(fuel_switch):
    t = fuel_switch.trace
    between = (t.t > 20.0) & (t.t < 65.0)
    error = np.abs(t.alpha_hat[between] - t.alpha_true[between]) / t.alpha_true[between]
    assert error.max() < 0.03


def test_regenerations_run_in_closed_loop_near_the_target(fuel_switch):
    m = fuel_switch.metrics
    assert m.regenerations == 2
    regen = fuel_switch.trace.mode == int(Mode.REGEN)
    assert np.mean(fuel_switch.trace.lambda_true[regen]) == pytest.approx(1.0, abs=0.05)
    lean = fuel_switch.trace.mode == int(Mode.OPEN_LOOP)
    assert np.mean(fuel_switch.trace.lambda_reference[regen]) == 1.0
    assert np.mean(fuel_switch.trace.lambda_reference[lean]) == 1.3


def test_no_frame_lost_no_fault_no_overrun(fuel_switch):
    assert fuel_switch.task_faults == 0
    assert fuel_switch.metrics.deadline_misses == 0
    for counters in fuel_switch.rx_counters.values():
        assert counters["checksum_errors"] == counters["stale"] == counters["lost"] == 0


def test_faults_go_limp_freeze_alpha_and_recover(calibration):
    result = run_scenario(calibration, "limp-faults")
    t, mode = result.trace.t, result.trace.mode
    limp = mode == int(Mode.LIMP)
    assert limp[(t > 8.1) & (t < 12.0)].all()  # λ sensor FAULT 8-12 s
    assert limp[(t > 16.1) & (t < 18.0)].all()  # MAF silent 16-18 s
    assert not limp[t > 23.0].any()  # recovered after the bad-checksum burst at 22.0-22.2 s
    frozen = result.trace.alpha_hat[(t > 8.1) & (t < 12.0)]
    assert np.ptp(frozen) == 0.0
    assert result.task_faults == 0
    assert result.rx_counters["LAMBDA"]["checksum_errors"] >= 20


DYNO_GAINS = {  # Section 3.6: the gains the dynamometer runs of Table 3-4 used
    "adaptation.gain_regular": 0.0025,
    "adaptation.gain_open_loop": 0.005,
    "adaptation.gain_regen": 0.0025,
}


@pytest.mark.slow
def test_slow_transition_orders_the_schemes_as_table_3_4_with_the_dyno_gains(calibration):
    mad = {
        scheme: run_scenario(
            with_updates(calibration, {**DYNO_GAINS, "adaptation.scheme": scheme}), "slow-transition-e85"
        ).metrics.lambda_mad
        for scheme in ("regular", "dual-gain", "scheduled")
    }
    assert mad["scheduled"] < mad["dual-gain"] < mad["regular"]
