"""INJECTOR_CMD handling: fuel per injection, E2E rejection, holding the last command."""

from __future__ import annotations

import pytest

from tests.hil_sim.conftest import Rig, pulse_for_lambda, steady

QUIET = {"injector": {"shot_noise": 0.0}}


def test_before_any_command_the_default_pulse_gives_lambda_1_3(make_rig) -> None:
    rig: Rig = make_rig(steady(**QUIET))
    rig.run_to(1.0, keep=False)
    assert rig.engine.stats.injections > 10
    assert rig.engine.truth.lambda_cylinder == pytest.approx(1.3, rel=1e-9)


def test_a_command_sets_the_fuel_of_the_following_injections(make_rig) -> None:
    rig: Rig = make_rig(steady(**QUIET))
    rig.run_to(0.5, keep=False)
    rig.command(2.3)
    rig.run_to(0.7, keep=False)
    assert rig.engine.truth.fuel_mg == pytest.approx((2.3 - 0.3) * 12.0)
    assert rig.engine.stats.commands_applied == 1


def test_commands_with_a_bad_checksum_are_ignored_and_counted(make_rig) -> None:
    rig: Rig = make_rig(steady(**QUIET))
    rig.run_to(0.5, keep=False)
    default_fuel = rig.engine.truth.fuel_mg
    rig.command(2.3, bad_checksum=True)
    rig.run_to(0.7, keep=False)
    assert rig.engine.truth.fuel_mg == default_fuel
    assert (rig.engine.stats.commands_rejected_checksum, rig.engine.stats.commands_applied) == (1, 0)


def test_a_repeated_counter_is_rejected_as_stale(make_rig) -> None:
    rig: Rig = make_rig(steady(**QUIET))
    rig.command(1.5)
    rig.run_to(0.1, keep=False)
    rig.command(2.3, repeat_counter=True)
    rig.run_to(0.3, keep=False)
    assert rig.engine.truth.fuel_mg == pytest.approx((1.5 - 0.3) * 12.0)
    assert rig.engine.stats.commands_rejected_counter == 1


def test_when_commands_stop_the_last_one_is_held(make_rig) -> None:
    rig: Rig = make_rig(steady(**QUIET))
    rig.command(pulse_for_lambda(rig, 1.0))
    rig.run_to(5.0, keep=False)
    assert rig.engine.truth.lambda_cylinder == pytest.approx(1.0, abs=1e-3)  # 1 µs pulse resolution


def test_a_pulse_within_the_dead_time_delivers_no_fuel_and_the_sensor_reads_its_upper_limit(make_rig) -> None:
    rig: Rig = make_rig(steady(**QUIET))
    rig.command(0.2)
    rig.run_to(3.0)
    assert rig.engine.truth.fuel_mg == 0.0
    assert rig.engine.truth.lambda_exhaust > 100.0
    late = [values["Lambda"] for t, values in rig.decoded("LAMBDA") if t > 2.0]
    assert late and all(value == 4.0 for value in late)
