"""The safe last command is LIMP's open-loop command, never a held regeneration, fuel cut only
when the engine is not known to turn."""

from __future__ import annotations

import math

import pytest

from ecu_runtime.calibration import Calibration
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.service.safe_command import safe_command


def test_in_limp_the_safe_command_is_exactly_what_limp_commands(lockstep):
    loop = lockstep("limp-faults")  # λ sensor FAULT from 8 to 12 s
    loop.run_until(10.0)
    status = loop.runtime.afr.status
    assert status.mode is Mode.LIMP
    command = safe_command(loop.runtime.afr, status.t_s)
    assert command.mode is Mode.LIMP and command.fuel_enabled
    assert command.pulse_ms == pytest.approx(status.pulse_ms, rel=1e-12)
    assert command.phi_command == pytest.approx(status.phi_command, rel=1e-12)


def test_during_regeneration_the_safe_command_returns_to_the_lean_reference(
    lockstep, calibration: Calibration
):
    loop = lockstep("fuel-switch-step")  # the trap asks for a regeneration at ≈ 5 s
    loop.run_until_mode(Mode.REGEN, limit_s=15.0)
    loop.run_until(loop.runtime.executive.clock.now() + 0.5)
    status = loop.runtime.afr.status
    assert status.mode is Mode.REGEN
    command = safe_command(loop.runtime.afr, status.t_s)
    lean_phi = 1.0 / calibration.references.open_loop_lambda
    assert command.phi_command == pytest.approx(lean_phi, rel=1e-9)
    assert status.lambda_reference < calibration.references.open_loop_lambda
    assert command.alpha_hat == loop.runtime.afr.controller.adapter.alpha_hat
    assert 0.0 < command.pulse_ms < status.pulse_ms * 1.5


def test_without_any_speed_seen_no_fuel_is_commanded(lockstep):
    loop = lockstep("steady-gasoline")
    command = safe_command(loop.runtime.afr, 0.0)  # before the first frame
    assert not command.fuel_enabled
    assert (command.pulse_ms, command.fuel_mg, command.phi_command) == (0.0, 0.0, 0.0)
    assert command.mode is Mode.LIMP
    assert math.isfinite(command.alpha_hat)
