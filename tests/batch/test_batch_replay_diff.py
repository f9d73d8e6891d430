"""The comparison of two replays' traces (`replay.calibration_diff`) on traces made to differ."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.replay.calibration_diff import compare_calibrations, run_lengths
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.simulation.recorder import FIELDS, Trace

PERIOD = 0.025
RESOLUTION = {"pulse_ms": 0.001, "fuel_mg": 0.01, "phi_command": 1e-4}
INIT, OPEN, REGEN, LIMP = (int(m) for m in (Mode.INIT, Mode.OPEN_LOOP, Mode.REGEN, Mode.LIMP))


def trace(modes: list[int], alpha: list[float] | None = None, pulse: list[float] | None = None) -> Trace:
    n = len(modes)
    columns = {name: np.zeros(n) for name in FIELDS}
    columns["t"] = np.arange(n) * PERIOD
    columns["mode"] = np.array(modes, dtype=np.int64)
    columns["alpha_hat"] = np.array(alpha if alpha is not None else [1.0] * n)
    columns["pulse_ms"] = np.array(pulse if pulse is not None else [2.0] * n)
    columns["phi_command"] = np.full(n, 0.77)
    columns["fuel_mg"] = np.full(n, 20.0)
    return Trace(period_s=PERIOD, **columns)


def test_identical_traces_agree_entirely() -> None:
    a = trace([INIT, OPEN, OPEN, REGEN, REGEN, OPEN], alpha=[1.0, 1.0, 0.99, 0.98, 0.97, 0.97])
    diff = compare_calibrations(a, a, RESOLUTION)
    assert diff.releases_compared == 6
    assert diff.commands_equal == 1.0
    assert diff.first_command_difference_s is None
    assert diff.alpha_hat_max_abs_diff == 0.0 and diff.pulse_max_abs_diff_ms == 0.0
    assert diff.same_mode_sequence and diff.first_mode_difference is None
    assert diff.limp_increase_s == 0.0 and diff.modes_not_in_baseline == []


def test_differences_below_the_bus_resolution_leave_commands_equal_but_are_measured() -> None:
    base = trace([OPEN] * 4, pulse=[2.0, 2.0, 2.0, 2.0])
    new = trace([OPEN] * 4, pulse=[2.0, 2.0002, 2.0, 2.0])  # under InjectorPulse's 0.001 ms
    diff = compare_calibrations(new, base, RESOLUTION)
    assert diff.commands_equal == 1.0
    assert diff.pulse_max_abs_diff_ms == pytest.approx(2e-4)
    assert diff.pulse_mean_abs_diff_ms == pytest.approx(0.5e-4)


def test_command_and_alpha_differences_are_counted_and_located() -> None:
    base = trace([OPEN] * 4, alpha=[1.0, 1.0, 1.0, 1.0], pulse=[2.0, 2.0, 2.0, 2.0])
    new = trace([OPEN] * 4, alpha=[1.0, 1.0, 0.99, 0.98], pulse=[2.0, 2.0, 2.01, 2.03])
    diff = compare_calibrations(new, base, RESOLUTION)
    assert diff.commands_equal == 0.5
    assert diff.first_command_difference_s == pytest.approx(2 * PERIOD)
    assert diff.alpha_hat_max_abs_diff == pytest.approx(0.02)
    assert diff.alpha_hat_mean_abs_diff == pytest.approx(0.03 / 4)
    assert diff.pulse_max_abs_diff_ms == pytest.approx(0.03)


def test_mode_sequences_their_first_difference_limp_time_and_new_modes() -> None:
    base = trace([INIT, OPEN, OPEN, REGEN, REGEN, OPEN, OPEN, OPEN])
    new = trace([INIT, OPEN, OPEN, OPEN, REGEN, LIMP, LIMP, OPEN])
    diff = compare_calibrations(new, base, RESOLUTION)
    assert diff.baseline_mode_runs == [
        ["INIT", 0.0, pytest.approx(PERIOD)],
        ["OPEN_LOOP", pytest.approx(PERIOD), pytest.approx(2 * PERIOD)],
        ["REGEN", pytest.approx(3 * PERIOD), pytest.approx(2 * PERIOD)],
        ["OPEN_LOOP", pytest.approx(5 * PERIOD), pytest.approx(3 * PERIOD)],
    ]
    assert [run[0] for run in diff.new_mode_runs] == ["INIT", "OPEN_LOOP", "REGEN", "LIMP", "OPEN_LOOP"]
    assert not diff.same_mode_sequence
    first = diff.first_mode_difference
    assert first is not None
    assert (first.t_s, first.new, first.baseline) == (pytest.approx(3 * PERIOD), "OPEN_LOOP", "REGEN")
    assert diff.new_limp_s == pytest.approx(2 * PERIOD) and diff.baseline_limp_s == 0.0
    assert diff.limp_increase_s == pytest.approx(2 * PERIOD)
    assert diff.modes_not_in_baseline == ["LIMP"]
    assert diff.commands_equal == pytest.approx(5 / 8)  # the mode is part of the command


def test_releases_are_paired_by_time_when_one_trace_is_longer() -> None:
    base = trace([OPEN] * 6)
    new = trace([OPEN] * 4)
    diff = compare_calibrations(new, base, RESOLUTION)
    assert diff.releases_compared == 4 and diff.commands_equal == 1.0


def test_an_empty_trace_has_no_runs_and_no_figures() -> None:
    empty = trace([])
    diff = compare_calibrations(empty, empty, RESOLUTION)
    assert run_lengths(empty) == []
    assert diff.releases_compared == 0 and diff.alpha_hat_max_abs_diff is None
