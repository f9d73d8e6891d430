"""Exhaust path: a true pure delay, then mixing (τ2·1500/N) and the sensor lag (τ3, aged)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.hil_sim.conftest import Rig, pulse_for_lambda, scenario_with, steady

QUIET = {"injector": {"shot_noise": 0.0}}


def expected_delay_ticks(speed_rpm: float) -> int:
    """540° from injection to exhaust-valve opening plus 20 ms of transport at 1500 rpm (≈ 80 ms)."""
    return round((540.0 / 360.0 * 60.0 / speed_rpm + 0.02 * 1500.0 / speed_rpm) * 1000)


def step_response(rig: Rig, pulse_ms: float, ticks: int) -> tuple[int, list[tuple[float, float, float]]]:
    """Send one pulse step; return the tick of the first injection using it and, per 1 ms tick
    from the command on, (injections, exhaust λ, noiseless sensor λ)."""
    rig.command(pulse_ms)
    start = round(rig.engine.now_s * 1000)
    injections_before = rig.engine.stats.injections
    trace, first_injection = [], None
    for k in range(1, ticks + 1):
        rig.run_to((start + k) / 1000, keep=False)
        truth = rig.engine.truth
        if first_injection is None and rig.engine.stats.injections > injections_before:
            first_injection = start + k
        trace.append((start + k, truth.lambda_exhaust, truth.lambda_sensor_true))
    assert first_injection is not None
    return first_injection, trace


@pytest.mark.parametrize("speed_rpm", [1500.0, 3000.0])
def test_exhaust_lambda_does_not_move_before_the_transport_delay(make_rig, speed_rpm: float) -> None:
    rig: Rig = make_rig(steady(speed_rpm, **QUIET))
    rig.run_to(0.5, keep=False)
    before = rig.engine.truth.lambda_exhaust
    injection, trace = step_response(rig, pulse_for_lambda(rig, 1.0), 400)
    delay = expected_delay_ticks(speed_rpm)
    assert all(lam == before for tick, lam, _ in trace if tick <= injection + delay)
    assert next(lam for tick, lam, _ in trace if tick == injection + delay + 1) < before


@pytest.mark.parametrize("speed_rpm", [1500.0, 3000.0])
def test_exhaust_mixing_is_a_first_order_lag_of_tau2_scaled_by_speed(make_rig, speed_rpm: float) -> None:
    rig: Rig = make_rig(steady(speed_rpm, **QUIET))
    rig.run_to(0.5, keep=False)
    phi_before = 1.0 / rig.engine.truth.lambda_exhaust
    injection, trace = step_response(rig, pulse_for_lambda(rig, 1.0), 600)
    phi_after = 1.0 / rig.engine.truth.lambda_cylinder
    tau_ticks = round(0.06 * 1500.0 / speed_rpm * 1000)
    arrival = injection + expected_delay_ticks(speed_rpm)
    phi_at_tau = 1.0 / next(lam for tick, lam, _ in trace if tick == arrival + tau_ticks)
    assert (phi_at_tau - phi_before) / (phi_after - phi_before) == pytest.approx(1 - math.exp(-1), abs=2e-3)


@pytest.mark.parametrize(("scenario", "tau_s"), [("fuel-switch-step", 0.2), ("aged-sensor", 0.3)])
def test_sensor_lag_has_the_scenario_time_constant(make_rig, scenario: str, tau_s: float) -> None:
    rig: Rig = make_rig(scenario_with(scenario, **QUIET))
    rig.run_to(0.5, keep=False)
    _, trace = step_response(rig, pulse_for_lambda(rig, 1.0), 800)
    mix = 1.0 / np.array([lam for _, lam, _ in trace])
    sensor = 1.0 / np.array([s for _, _, s in trace])
    # 1 ms recurrence s[k] = s[k-1] + a (m[k] - s[k-1]): least squares for a, then τ = -dt / ln(1 - a)
    drive, change = mix[1:] - sensor[:-1], np.diff(sensor)
    a = float(drive @ change / (drive @ drive))
    assert -0.001 / math.log(1.0 - a) == pytest.approx(tau_s, rel=1e-6)


def test_sensor_ageing_raises_tau_linearly_and_flags_the_sensor_aged(make_rig) -> None:
    ageing = {"tau_s": 0.2, "ageing": {"to_tau_s": 0.3, "start_s": 1.0, "end_s": 3.0}}
    rig: Rig = make_rig(steady(lambda_sensor=ageing))
    rig.run_to(0.9, keep=False)
    assert (rig.engine.truth.sensor_tau_s, rig.engine.truth.sensor_aged) == (0.2, False)
    rig.run_to(2.0, keep=False)
    assert rig.engine.truth.sensor_tau_s == pytest.approx(0.25)
    rig.run_to(4.0)
    assert rig.engine.truth.sensor_tau_s == pytest.approx(0.3)
    assert rig.decoded("HIL_TRUTH")[-1][1]["TrueSensorAged"] == 1


def test_intake_manifold_lags_the_cylinder_air_behind_the_maf_on_a_load_step(make_rig) -> None:
    profile = [
        {"t_s": 0.0, "speed_rpm": 1500.0, "load": 0.4},
        {"t_s": 1.0, "speed_rpm": 1500.0, "load": 0.4},
        {"t_s": 1.01, "speed_rpm": 1500.0, "load": 0.8},
    ]
    rig: Rig = make_rig(scenario_with("steady-gasoline", profile=profile, maf_sensor={"noise": 0.0}))
    rig.run_to(1.05)
    maf = rig.decoded("MAF")[-1][1]["AirMassFlow"]
    air = rig.engine.truth.air_g_per_s
    rig.run_to(1.5, keep=False)
    final = rig.engine.truth.air_g_per_s
    assert air < maf
    # 40 ms after the step, 40 ms manifold time constant: 1 - e^-1 of the way
    assert (air - final / 2) / (final / 2) == pytest.approx(1 - math.exp(-1), abs=0.1)
