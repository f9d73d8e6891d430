"""Fuel per injection (3.3), pulse width, injector limits and the ethanol-content estimate."""

from __future__ import annotations

import pytest

from ecu_runtime.control.fueling import InjectorModel, ethanol_content_percent, fuel_command

INJECTOR = InjectorModel(
    static_flow_g_per_s=12.0, dead_time_ms=0.3, min_pulse_ms=0.4, max_pulse_ms=20.0, cylinders=1
)


def test_fuel_mass_and_pulse_follow_eq_3_3():
    command = fuel_command(1 / 1.3, 1.0, 14.6, air_g_per_s=5.0, speed_rpm=1500.0, injector=INJECTOR)
    fuel_mg = 5.0 * (1 / 1.3) / 14.6 * 1000.0 / 12.5  # 12.5 injections per second
    assert command.fuel_mg == pytest.approx(fuel_mg)
    assert command.pulse_ms == pytest.approx(0.3 + fuel_mg / 12.0)
    assert command.phi_applied == 1 / 1.3
    assert not command.saturated


def test_lower_alpha_estimate_means_more_fuel():
    gasoline = fuel_command(0.8, 1.0, 14.6, 5.0, 1500.0, INJECTOR)
    e85 = fuel_command(0.8, 0.664, 14.6, 5.0, 1500.0, INJECTOR)
    assert e85.fuel_mg == pytest.approx(gasoline.fuel_mg / 0.664)


def test_fuel_is_shared_among_cylinders():
    four = InjectorModel(12.0, 0.3, 0.4, 20.0, cylinders=4)
    assert fuel_command(0.8, 1.0, 14.6, 20.0, 3000.0, four).fuel_mg == pytest.approx(
        fuel_command(0.8, 1.0, 14.6, 5.0, 3000.0, INJECTOR).fuel_mg
    )


def test_pulse_limit_reports_the_fuel_and_phi_actually_delivered():
    command = fuel_command(1.0, 1.0, 14.6, air_g_per_s=200.0, speed_rpm=1500.0, injector=INJECTOR)
    assert command.saturated
    assert command.pulse_ms == 20.0
    assert command.fuel_mg == pytest.approx((20.0 - 0.3) * 12.0)
    assert command.phi_applied == pytest.approx(command.fuel_mg * 12.5 / 1000.0 / 200.0 * 14.6)
    assert command.phi_applied < 1.0


@pytest.mark.parametrize(("air", "speed"), [(0.0, 1500.0), (5.0, 0.0), (-1.0, 1500.0)])
def test_no_fuel_without_air_or_speed(air, speed):
    with pytest.raises(ValueError, match="air"):
        fuel_command(0.8, 1.0, 14.6, air, speed, INJECTOR)


@pytest.mark.parametrize(("alpha", "percent"), [(1.0, 0.0), (9.7 / 14.6, 85.0), ((1 + 9.7 / 14.6) / 2, 42.5)])
def test_ethanol_content_is_linear_in_alpha(alpha, percent):
    assert ethanol_content_percent(alpha, 9.7 / 14.6, 85.0) == pytest.approx(percent)
