"""The failure table of runtime/modes.py, row by row."""

from __future__ import annotations

import pytest

from ecu_runtime.runtime.modes import Mode, ModeManager, ModeSettings
from ecu_runtime.runtime.sensor_inputs import SensorInputs

SETTINGS = ModeSettings(
    open_loop_lambda=1.3,
    regen_lambda=1.0,
    lambda_warmup_timeout_s=20.0,
    nominal_air_g_per_s_per_krpm=3.5,
    air_ratio_time_constant_s=0.025,  # learn in one step, to keep the tests short
    sample_time_s=0.025,
)
HEALTHY = SensorInputs(1500.0, 5.0, 1.3, regen_requested=False, target_lambda=None)


def manager_after_warmup() -> ModeManager:
    manager = ModeManager(SETTINGS)
    manager.decide(HEALTHY, 0.0)
    return manager


def with_(**changes) -> SensorInputs:
    values = {
        "speed_rpm": 1500.0,
        "air_g_per_s": 5.0,
        "lambda_measured": 1.3,
        "regen_requested": False,
        "target_lambda": None,
    }
    values.update(changes)
    return SensorInputs(**values)


def test_init_while_lambda_warms_up_then_open_loop():
    manager = ModeManager(SETTINGS)
    warming = manager.decide(with_(lambda_measured=None), 0.0)
    assert warming.mode is Mode.INIT
    assert not warming.adapt and not warming.closed_loop and warming.fuel_enabled
    assert manager.decide(HEALTHY, 1.0).mode is Mode.OPEN_LOOP


def test_warmup_timeout_declares_limp():
    manager = ModeManager(SETTINGS)
    manager.decide(with_(lambda_measured=None), 0.0)
    assert manager.decide(with_(lambda_measured=None), 20.0).mode is Mode.LIMP


def test_regen_request_closes_the_loop_on_target_lambda():
    decision = manager_after_warmup().decide(with_(regen_requested=True, target_lambda=0.98), 1.0)
    assert decision.mode is Mode.REGEN
    assert decision.closed_loop and decision.adapt
    assert decision.lambda_reference == 0.98


def test_regen_without_target_uses_calibrated_regen_lambda():
    decision = manager_after_warmup().decide(with_(regen_requested=True), 1.0)
    assert decision.lambda_reference == 1.0


def test_lambda_invalid_is_limp_open_loop_frozen_alpha_and_regen_refused():
    decision = manager_after_warmup().decide(with_(lambda_measured=None, regen_requested=True), 1.0)
    assert decision.mode is Mode.LIMP
    assert not decision.closed_loop and not decision.adapt
    assert decision.lambda_reference == 1.3


def test_maf_invalid_uses_learned_speed_density_air():
    manager = manager_after_warmup()  # learned 5 g/s at 1500 rpm
    decision = manager.decide(with_(air_g_per_s=None, speed_rpm=3000.0), 1.0)
    assert decision.mode is Mode.LIMP
    assert decision.air_estimated
    assert decision.air_g_per_s == pytest.approx(10.0)


def test_maf_never_valid_uses_nominal_speed_density():
    manager = ModeManager(SETTINGS)
    decision = manager.decide(with_(air_g_per_s=None), 0.0)
    assert decision.air_g_per_s == pytest.approx(3.5 * 1.5)


def test_speed_invalid_holds_last_speed():
    manager = manager_after_warmup()
    decision = manager.decide(with_(speed_rpm=None), 1.0)
    assert decision.mode is Mode.LIMP
    assert decision.speed_rpm == 1500.0 and decision.fuel_enabled


def test_no_fuel_when_speed_was_never_valid():
    decision = ModeManager(SETTINGS).decide(with_(speed_rpm=None), 0.0)
    assert not decision.fuel_enabled


def test_recovery_when_signals_return():
    manager = manager_after_warmup()
    assert manager.decide(with_(lambda_measured=None), 1.0).mode is Mode.LIMP
    assert manager.decide(HEALTHY, 1.025).mode is Mode.OPEN_LOOP
